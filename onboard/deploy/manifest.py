"""A bundle's manifest (`manifest.json`): what is in it and how to know it is intact.

{"format": "legged-mcl-bundle", "format_version": 1, "created": UTC time,
 "package": {"name", "version", "wheel"}, "code": {"commit", "describe", "dirty"},
 "target": {"platform", "python", ...}, "requirements": {package: version bundled},
 "robot": {"config", "field", "calibration", "colour_table", "map", "sources"},
 "calibration": {"file", "provenance", "statistics"}, "budget": {the self-benchmark
 measured at bundle time}, "files": {relative path: {"sha256", "bytes"}}}
Paths are relative to the bundle's folder (and to an installed release's, which
holds the same `robot/` and `bench/` files).
"""

import hashlib
import json
import os
from pathlib import Path

from onboard.errors import DeployError
from onboard.safe_files import open_regular, read_regular

MANIFEST = "manifest.json"
FORMAT = "legged-mcl-bundle"
FORMAT_VERSION = 1
MAX_MANIFEST_BYTES = 4 * 1024 * 1024


def file_sha256(path) -> str:
    """SHA-256 (hex) of a regular file, read in 1 MB chunks."""
    h = hashlib.sha256()
    with open_regular(path) as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def describe_files(folder, relpaths) -> dict:
    """{relative path: {"sha256", "bytes"}} of files under `folder`."""
    out = {}
    for rel in sorted(relpaths):
        path = Path(folder) / rel
        out[rel] = {"sha256": file_sha256(path), "bytes": path.stat().st_size}
    return out


def read_manifest(folder) -> dict:
    """The manifest of a bundle or installed release; DeployError naming what is wrong."""
    path = Path(folder) / MANIFEST
    try:
        data = json.loads(read_regular(path, MAX_MANIFEST_BYTES, text=True))
    except FileNotFoundError:
        raise DeployError(f"{path}: no manifest (not a bundle made by `legged-mcl deploy bundle`)") from None
    except (OSError, UnicodeDecodeError) as e:
        raise DeployError(f"{path}: cannot read: {getattr(e, 'strerror', None) or e}") from None
    except ValueError as e:
        raise DeployError(f"{path}: not valid JSON: {e}") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise DeployError(f"{path}: not a legged-mcl bundle manifest")
    if data.get("format_version") != FORMAT_VERSION:
        raise DeployError(f"{path}: manifest format version {data.get('format_version')!r}; this legged-mcl reads "
                          f"{FORMAT_VERSION}")
    files = data.get("files")
    if not isinstance(files, dict) or not all(_entry_ok(k, v) for k, v in files.items()):
        raise DeployError(f"{path}: 'files' must map relative paths to {{sha256, bytes}}")
    return data


def _entry_ok(rel, entry):
    return (isinstance(rel, str) and rel and not os.path.isabs(rel) and ".." not in Path(rel).parts
            and isinstance(entry, dict) and isinstance(entry.get("sha256"), str) and isinstance(entry.get("bytes"), int))


def verify_files(folder, manifest, under=None) -> list:
    """One line per problem with the files the manifest lists (only those under the
    folders `under` names, when given): missing, changed size, changed SHA-256."""
    problems = []
    for rel, entry in sorted(manifest["files"].items()):
        if under is not None and rel.split("/")[0] not in under:
            continue
        path = Path(folder) / rel
        try:
            size = path.stat().st_size
            if size != entry["bytes"]:
                problems.append(f"{path}: {size} bytes, the manifest says {entry['bytes']} (altered or truncated)")
            elif file_sha256(path) != entry["sha256"]:
                problems.append(f"{path}: SHA-256 differs from the manifest (altered after bundling)")
        except FileNotFoundError:
            problems.append(f"{path}: missing (listed in the manifest)")
        except OSError as e:
            problems.append(f"{path}: cannot read: {e.strerror or e}")
    return problems


def bundle_path(folder, manifest, *keys):
    """The path of a file the manifest names (e.g. "robot", "config"), or None."""
    value = manifest
    for k in keys:
        value = value.get(k) if isinstance(value, dict) else None
    return Path(folder) / value if isinstance(value, str) and value else None
