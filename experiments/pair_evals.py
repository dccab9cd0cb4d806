"""Pair the learned teams of several ``hmars eval --json`` files on their shared episodes.

For teams one version of hmars_rl cannot load together (a checkpoint whose observation layout
an earlier version built is refused by later ones): each file is written by the version that
plays its team, on the same maps and episode seeds, and the teacher's episodes, played in each
file, are checked equal first (same maps, same mines: otherwise the pairing means nothing)::

    python experiments/pair_evals.py out/eval_a.json out/eval_b.json --json out/pair.json

Prints each file's teams (defused, with the ratio to the teacher), each team's episodes against
the teacher's (ahead, level, behind, and the share of the gap carried by the episodes at least
``--short-by`` mines behind: :func:`against_teacher`), and every team against the first one,
paired as ``hmars eval`` pairs checkpoints (:func:`compare_to_first`).
"""

from __future__ import annotations

import argparse
import json
import sys


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("evals", nargs="+", help="JSON files of hmars eval (the teacher's episodes are the first file's)")
    ap.add_argument("--reference", default=None, help="the team the others are paired against (default: the first)")
    ap.add_argument("--tail", type=int, default=3,
                    help="also count each team's episodes with at most this many defused")
    ap.add_argument("--short-by", type=int, default=3,
                    help="also count each team's episodes at least this many mines behind the teacher's, and their share")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()

    from hmars_rl.evaluation.evaluate import compare_to_first, format_comparison, summarise

    episodes, teams, teacher, seen = [], [], {}, set()
    for path in args.evals:
        played = json.load(open(path))["episodes"]
        for e in played:
            if e["planner"] == "hmars":
                key, outcome = (e["map"], e["seed"]), (e["confirmed"], e["defused"], e["steps"])
                if teacher.setdefault(key, outcome) != outcome:
                    sys.exit(f"{path}: the teacher's episode {key} differs from an earlier file's "
                             f"({outcome} against {teacher[key]}): not the same episodes")
            elif e.get("checkpoint") and f"{e['checkpoint']}@{path}" not in seen:
                seen.add(f"{e['checkpoint']}@{path}")
                # the same path in two files (a checkpoint retrained in place) is two teams
                team = e["checkpoint"] if e["checkpoint"] not in teams else f"{e['checkpoint']} ({path})"
                teams.append(team)
                episodes += [{**x, "checkpoint": team} for x in played if x.get("checkpoint") == e["checkpoint"]]
    if args.reference:
        if args.reference not in teams:
            sys.exit(f"--reference {args.reference}: not among the teams {teams}")
        teams.insert(0, teams.pop(teams.index(args.reference)))
    refs = [{**e, "checkpoint": None} for e in json.load(open(args.evals[0]))["episodes"] if e["planner"] == "hmars"]
    per_team = {c: summarise([e for e in episodes if e["checkpoint"] == c] + refs)["learned"] for c in teams}
    tails = {c: sum(e["defused"] <= args.tail for e in episodes if e["checkpoint"] == c) for c in teams}
    tails["teacher"] = sum(e["defused"] <= args.tail for e in refs)
    for c, s in per_team.items():
        d, r = s["defused"], s.get("defused_vs_hmars")
        ratio = f", {r['ratio']:.3f} [{r['ci95'][0]:.3f}, {r['ci95'][1]:.3f}] of the teacher" if r else ""
        print(f"{c}: defused {d['mean']:.2f} [{d['ci95'][0]:.2f}, {d['ci95'][1]:.2f}]{ratio}; "
              f"{tails[c]} of {s['episodes']} episodes at most {args.tail}")
    print(f"teacher: {tails['teacher']} of {len(refs)} episodes at most {args.tail} defused")
    gaps = {c: against_teacher([e for e in episodes if e["checkpoint"] == c], teacher, args.short_by) for c in teams}
    for c, g in gaps.items():
        print(f"{c} against the teacher, episode by episode: {g['ahead']} ahead, {g['level']} level, "
              f"{g['behind']} behind, net {g['net']:+d} mines; the {g['far_behind']} episodes at least "
              f"{args.short_by} behind carry {g['far_behind_net']:+d}")
    versus = compare_to_first(episodes, teams)
    print(format_comparison(teams[0], versus))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"evals": args.evals, "teams": teams, "per_team": per_team, "versus_first": versus,
                       f"episodes_with_at_most_{args.tail}_defused": tails,
                       f"against_teacher_short_by_{args.short_by}": gaps}, f, indent=1)


def against_teacher(played: list, teacher: dict, short_by: int) -> dict:
    """How a team's episodes compare with the teacher's on the same (map, seed): how many are
    ahead, level and behind, the net difference in defused mines, and how much of it the
    episodes at least ``short_by`` mines behind carry (where the gap to the teacher lies).

    :param teacher: ``(map, seed) -> (confirmed, defused, steps)`` of the teacher's episodes."""
    diffs = [e["defused"] - teacher[(e["map"], e["seed"])][1] for e in played if (e["map"], e["seed"]) in teacher]
    far = [d for d in diffs if d <= -short_by]
    return {"episodes": len(diffs), "ahead": sum(d > 0 for d in diffs), "level": sum(d == 0 for d in diffs),
            "behind": sum(d < 0 for d in diffs), "net": sum(diffs), "far_behind": len(far), "far_behind_net": sum(far)}


if __name__ == "__main__":
    main()
