"""``hmars maps fetch``: against a local HTTP server (never the internet), with the SHA-256 check."""

from __future__ import annotations

import functools
import hashlib
import http.server
import threading
import zipfile

import pytest

from hmars_rl.cli.main import main
from hmars_rl.errors import ConfigError, MapError
from hmars_rl.world.fetch import fetch_map, known_sums
from hmars_rl.world.maps import SHIPPED_MAPS_DIR

DEN = (SHIPPED_MAPS_DIR / "den312d.map").read_bytes()


class Quiet(http.server.SimpleHTTPRequestHandler):
    def log_message(self, *args) -> None:  # keep stderr for the command's own error line
        pass


@pytest.fixture
def site(tmp_path):
    """A local server of a folder: den312d.map.zip (the real bytes), a tampered copy, a plain .map."""
    root = tmp_path / "site"
    root.mkdir()
    with zipfile.ZipFile(root / "den312d.map.zip", "w") as z:
        z.writestr("den312d.map", DEN)
    with zipfile.ZipFile(root / "maze-32-32-2.map.zip", "w") as z:
        z.writestr("maze-32-32-2.map", (SHIPPED_MAPS_DIR / "maze-32-32-2.map").read_bytes() + b"\n")  # one byte off
    (root / "Mine_0.map.zip").write_bytes(DEN)  # not a zip: taken as the map itself
    handler = functools.partial(Quiet, directory=str(root))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{server.server_address[1]}"
    server.shutdown()
    server.server_close()


def test_a_known_map_is_fetched_checked_and_kept_once(site, tmp_path):
    dest = tmp_path / "maps"
    r = fetch_map("den312d", dest, base_url=site)
    assert r["status"] == "fetched" and (dest / "den312d.map").read_bytes() == DEN
    assert r["sha256"] == known_sums()["den312d"] == hashlib.sha256(DEN).hexdigest()
    assert fetch_map("den312d", dest, base_url=site)["status"] == "present"
    assert len(known_sums()) >= 15 and "Boston_0_1024" in known_sums()


def test_content_that_does_not_match_its_sum_is_not_kept(site, tmp_path):
    dest = tmp_path / "maps"
    with pytest.raises(MapError, match="is not the expected"):
        fetch_map("maze-32-32-2", dest, base_url=site)
    assert not dest.exists() or not list(dest.iterdir())


def test_an_unknown_map_needs_a_sum_or_no_verify(site, tmp_path):
    with pytest.raises(ConfigError, match="no known SHA-256 for 'Mine_0'"):
        fetch_map("Mine_0", tmp_path, base_url=site)
    with pytest.raises(MapError, match="is not the expected"):
        fetch_map("Mine_0", tmp_path, base_url=site, sha256="0" * 64)
    r = fetch_map("Mine_0", tmp_path, base_url=site, sha256=hashlib.sha256(DEN).hexdigest())
    assert r["status"] == "fetched" and (tmp_path / "Mine_0.map").read_bytes() == DEN
    assert fetch_map("Mine_0", tmp_path / "b", base_url=site, verify=False)["status"] == "fetched"
    with pytest.raises(MapError, match="HTTP 404"):
        fetch_map("Nowhere_0", tmp_path, base_url=site, verify=False)
    with pytest.raises(ConfigError, match="not a map name"):
        fetch_map("../etc/passwd", tmp_path, base_url=site)


def test_the_command(site, tmp_path, capsys):
    assert main(["maps", "fetch", "den312d", "--dest", str(tmp_path), "--base-url", site]) == 0
    assert "fetched" in capsys.readouterr().out and (tmp_path / "den312d.map").exists()
    assert main(["maps", "fetch", "maze-32-32-2", "--dest", str(tmp_path), "--base-url", site]) == 2
    err = capsys.readouterr().err
    assert err.startswith("hmars: error:") and "is not the expected" in err and len(err.strip().splitlines()) == 1
    assert main(["maps", "fetch", "a", "b", "--sha256", "0" * 64, "--dest", str(tmp_path)]) == 2
