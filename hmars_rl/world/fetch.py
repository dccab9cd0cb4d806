"""``hmars maps fetch``: Moving AI maps downloaded, checked against their SHA-256, and kept.

A map ``NAME`` is fetched from ``{base_url}/{NAME}.map.zip`` (the Moving AI benchmark site
serves each map as a zip holding ``NAME.map``; a plain ``.map`` answer is taken as it is), and
its ``.map`` bytes must have the SHA-256 listed for it: in ``maps_data/MOVINGAI_SHA256SUMS``
(the maps of the full set this project was checked with, street maps 256 and 1024 included), or
given by the caller for any other map. A map without a known sum is refused unless the caller
accepts that explicitly (``verify=False``). Nothing is written before the check passes; the file
is written to a temporary name and renamed, so a stopped download leaves no half map. Maps go
to ``dest`` (default ``$HMARS_MAPS_DIR``, else ``./maps``), where ``--maps-dir`` or
``HMARS_MAPS_DIR`` find them.
"""

from __future__ import annotations

import hashlib
import io
import os
import re
import urllib.error
import urllib.parse
import urllib.request
import zipfile
from pathlib import Path

from hmars_rl.errors import ConfigError, MapError
from hmars_rl.world.maps import MOVINGAI_URL, SHIPPED_MAPS_DIR

#: Where each map's zip lies on the Moving AI site.
MAP_BASE_URL = MOVINGAI_URL + "/mapf"
#: The SHA-256 of every ``.map`` of the full set, ``<hex>  <NAME>.map`` a line.
KNOWN_SUMS = SHIPPED_MAPS_DIR / "MOVINGAI_SHA256SUMS"
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,99}$")
_TIMEOUT_S = 60.0


def known_sums(path: str | Path = KNOWN_SUMS) -> dict[str, str]:
    """``{NAME: sha256 hex}`` of the maps whose content is known."""
    out = {}
    for line in Path(path).read_text().splitlines():
        if line.strip():
            digest, name = line.split()
            out[name.removesuffix(".map")] = digest.lower()
    return out


def default_dest() -> Path:
    """``$HMARS_MAPS_DIR`` when set, else ``./maps``."""
    return Path(os.environ.get("HMARS_MAPS_DIR") or "maps")


def _map_bytes(payload: bytes, name: str, url: str) -> bytes:
    """The ``NAME.map`` inside a zip answer, or the answer itself when it is not a zip."""
    if not payload.startswith(b"PK"):
        return payload
    try:
        with zipfile.ZipFile(io.BytesIO(payload)) as z:
            members = [m for m in z.namelist() if Path(m).name == f"{name}.map"]
            if not members:
                raise MapError(f"{url}: the zip holds no {name}.map (it has {', '.join(z.namelist()[:5])})")
            return z.read(members[0])
    except zipfile.BadZipFile:
        raise MapError(f"{url}: not a valid zip file") from None


def fetch_map(name: str, dest: str | Path | None = None, *, base_url: str = MAP_BASE_URL,
              sha256: str | None = None, verify: bool = True, overwrite: bool = False) -> dict:
    """Download map ``name`` and keep it as ``dest/NAME.map`` once its SHA-256 checks out.

    :param name: the Moving AI map name, e.g. ``Boston_0_1024`` (no suffix).
    :param dest: the folder kept in (default :func:`default_dest`).
    :param base_url: the site's map folder (a test serves its own).
    :param sha256: the expected digest (default: the known one for ``name``).
    :param verify: False: keep a map whose sum is not known (never one whose sum differs).
    :param overwrite: replace a file already there (default: a matching one is kept, another refused).
    :return: ``{'name', 'path', 'sha256', 'bytes', 'status'}``, status ``fetched`` or ``present``.
    :raises ConfigError: a bad name, an unknown sum while verifying, a different file in the way.
    :raises MapError: the download fails, or its content does not match the sum.
    """
    if not _NAME.match(name) or name.endswith(".map"):
        raise ConfigError(f"maps fetch: {name!r} is not a map name (e.g. Boston_0_1024, no suffix or path)")
    expected = (sha256 or known_sums().get(name) or "").lower() or None
    if expected is not None and not re.fullmatch(r"[0-9a-f]{64}", expected):
        raise ConfigError(f"maps fetch: --sha256 must be 64 hex digits, got {sha256!r}")
    if expected is None and verify:
        raise ConfigError(f"maps fetch: no known SHA-256 for {name!r}; give --sha256 HEX, or --no-verify to keep it "
                          f"unchecked (known: {len(known_sums())} maps of {KNOWN_SUMS.name})")
    folder = Path(dest) if dest is not None else default_dest()
    target = folder / f"{name}.map"
    if target.exists() and not overwrite:
        have = hashlib.sha256(target.read_bytes()).hexdigest()
        if expected is None or have == expected:
            return {"name": name, "path": str(target), "sha256": have, "bytes": target.stat().st_size,
                    "status": "present"}
        raise ConfigError(f"maps fetch: {target} exists with another SHA-256 ({have[:12]}...); --overwrite to replace it")
    if urllib.parse.urlparse(base_url).scheme not in ("http", "https", "file"):
        raise ConfigError(f"maps fetch: --base-url must be an http(s):// or file:// address, got {base_url!r}")
    url = f"{base_url.rstrip('/')}/{name}.map.zip"
    try:
        with urllib.request.urlopen(url, timeout=_TIMEOUT_S) as resp:
            payload = resp.read()
    except urllib.error.HTTPError as exc:
        raise MapError(f"{url}: HTTP {exc.code} {exc.reason}") from None
    except (urllib.error.URLError, OSError) as exc:
        raise MapError(f"{url}: cannot download ({getattr(exc, 'reason', exc)})") from None
    data = _map_bytes(payload, name, url)
    got = hashlib.sha256(data).hexdigest()
    if expected is not None and got != expected:
        raise MapError(f"{url}: SHA-256 {got[:16]}... is not the expected {expected[:16]}...; nothing kept")
    folder.mkdir(parents=True, exist_ok=True)
    tmp = target.with_suffix(".map.part")
    tmp.write_bytes(data)
    os.replace(tmp, target)
    return {"name": name, "path": str(target), "sha256": got, "bytes": len(data), "status": "fetched"}
