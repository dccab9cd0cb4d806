"""``hmars serve``: the live guidance service for a study simulator (docs/SERVICE.md).

Listens on loopback by default; sessions start from the experiment config's simulator and
guidance sections (``--config``). ``--schemas DIR`` writes the protocol's JSON Schemas and
stops; ``--analyse LOG`` replays a session log offline into the study's leadership and fluency
measures and stops. Ctrl-C or SIGTERM stops the service; its sessions stay resumable from
their logs.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
from pathlib import Path

import torch

from hmars_rl.cli.common import (
    add_common,
    check_outputs,
    env_config_for_map,
    nonneg_int,
    positive_int,
    write_json,
)
from hmars_rl.errors import ConfigError
from hmars_rl.service.analysis import analyse_log
from hmars_rl.service.protocol import client_schema, server_schema
from hmars_rl.service.server import Service, ServiceConfig
from hmars_rl.service.workers import SessionStore

#: The environment variable a token may come from (a flag would show it in the process list).
TOKEN_ENV = "HMARS_SERVE_TOKEN"
SCHEMA_FILES = {"service_client.schema.json": client_schema, "service_server.schema.json": server_schema}


def port_number(text: str) -> int:
    """An argparse type: a TCP port, 0 (any free one) to 65535."""
    value = nonneg_int(text)
    if value > 65535:
        raise argparse.ArgumentTypeError(f"must lie in [0, 65535], got {value}")
    return value


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register the ``serve`` verb on the ``hmars`` subparsers."""
    d = ServiceConfig()
    p = subparsers.add_parser("serve", help="the live guidance service for a study simulator (WebSockets)")
    p.add_argument("--host", default=d.host, help=f"interface to listen on (default {d.host}, loopback)")
    p.add_argument("--port", type=port_number, default=d.port, help=f"TCP port (default {d.port}; 0: any free port)")
    p.add_argument("--token-env", action="store_true",
                   help=f"require the shared secret in ${TOKEN_ENV} from every client (?token= or Authorization: Bearer)")
    p.add_argument("--log-dir", default=d.log_dir, help=f"folder of the per-session logs (default {d.log_dir})")
    p.add_argument("--no-resume", action="store_true", help="do not resume the open sessions of --log-dir at start")
    p.add_argument("--workers", type=positive_int, default=d.workers, help=f"planning threads, or processes with --processes (default {d.workers})")
    p.add_argument("--processes", action="store_true",
                   help="run the sessions in --workers processes (every core) instead of threads (one core)")
    p.add_argument("--max-sessions", type=positive_int, default=d.max_sessions, help=f"open sessions at most (default {d.max_sessions})")
    p.add_argument("--torch-threads", type=positive_int, default=1, help="torch threads (default 1: the workers share the cores)")
    p.add_argument("--fsync", action="store_true", help="sync every log line to the disk")
    p.add_argument("--schemas", default=None, metavar="DIR", help="write the protocol's JSON Schemas to DIR and stop")
    p.add_argument("--analyse", default=None, metavar="LOG", help="replay a session log into leadership and fluency, and stop")
    add_common(p)
    p.set_defaults(func=run)
    return p


def write_schemas(folder: str | Path) -> list[Path]:
    out = []
    for name, schema in SCHEMA_FILES.items():
        path = Path(folder) / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(schema(), indent=2) + "\n")
        out.append(path)
    return out


def service_config(args: argparse.Namespace) -> ServiceConfig:
    token = None
    if args.token_env:
        token = os.environ.get(TOKEN_ENV)
        if not token:
            raise ConfigError(f"--token-env: ${TOKEN_ENV} is not set or empty")
    cfg = ServiceConfig(host=args.host, port=args.port, token=token, log_dir=args.log_dir, resume=not args.no_resume,
                        workers=args.workers, max_sessions=args.max_sessions, fsync=args.fsync,
                        processes=args.processes)
    cfg.validate()
    return cfg


async def serve_until_signal(service: Service) -> None:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    async with service.running() as port:
        cfg = service.config
        print(f"hmars serve: listening on ws://{cfg.host}:{port} (logs in {cfg.log_dir}; "
              f"{len(service.resumed)} session(s) resumed"
              f"{', ' + str(len(service.resume_errors)) + ' log(s) not resumable' if service.resume_errors else ''})",
              flush=True)
        for sid, why in service.resume_errors.items():
            print(f"hmars serve: not resumed {sid}: {why}", flush=True)
        await stop.wait()
    print("hmars serve: stopped", flush=True)


def run(args: argparse.Namespace) -> int:
    """Run ``hmars serve`` (see the module docstring); returns the exit code."""
    check_outputs(args, files=("json",), folders=("schemas",))
    if args.schemas:
        for path in write_schemas(args.schemas):
            print(f"schema written to {path}")
        return 0
    exp = env_config_for_map(args)
    exp.env.validate()
    cfg = service_config(args)
    torch.set_num_threads(args.torch_threads)
    if args.analyse:
        if not Path(args.analyse).is_file():
            raise ConfigError(f"--analyse: no such file {args.analyse}")
        store = SessionStore(cfg.log_dir, False, exp.env, exp.guidance)
        result = analyse_log(args.analyse, store.open_session)
        print(json.dumps(result, indent=1))
        write_json(args.json, result)
        return 0
    service = Service(cfg, exp.env, exp.guidance)
    check_outputs(args, folders=("log_dir",))
    try:
        asyncio.run(serve_until_signal(service))
    except OSError as exc:  # the port is taken, or the host is not an interface of this machine
        raise ConfigError(f"--host/--port: cannot listen on {cfg.host}:{cfg.port} ({exc.strerror or exc})") from None
    finally:
        service.shutdown()
    return 0
