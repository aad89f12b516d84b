"""The results store: crash-safe, resumable, one atomically written file per finished group.

Layout of a sweep directory::

    manifest.json            schema version, package versions, git revision, the sweep
    groups/<group id>.json   the group's cell records
    groups/<group id>.npz    their tick-resolution trajectories
    runs.jsonl               one line per run of the sweep (start, wall time, groups run)

A group file appears only once complete (write to a temporary file, fsync, rename), so a
killed sweep leaves either nothing or a whole group; rerunning skips what is there. A group
file that is nevertheless unreadable (truncated by a full disk, or a kill on a filesystem
without atomic rename) is named on resume, moved aside (``<id>.json.corrupt``) and its group
run again. A store that cannot be written (disk full, read-only) stops the sweep at once with
:class:`StoreWriteError`, naming the path; nothing half-written counts as done.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import zipfile
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from columna_gym import files

#: zlib level of the trajectory archives: 1 compresses these smooth float arrays almost as
#: well as numpy's default (6) in a fraction of the time (the commit was a third of a sweep)
NPZ_LEVEL = 1


def npz_bytes(arrays: dict[str, np.ndarray], *, level: int = NPZ_LEVEL) -> bytes:
    """An ``.npz`` archive (what ``np.savez_compressed`` writes) at the given zlib level;
    ``np.load`` reads it as any npz."""
    import io
    import zipfile

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED, compresslevel=level) as zf:
        for name, arr in arrays.items():
            with zf.open(f"{name}.npy", "w", force_zip64=True) as fh:
                np.lib.format.write_array(fh, np.asanyarray(arr), allow_pickle=False)
    return buf.getvalue()


__all__ = [
    "SCHEMA_VERSION",
    "Store",
    "StoreCorruptError",
    "StoreVersionError",
    "StoreWriteError",
    "SweepSet",
    "SweepSetError",
    "atomic_write",
    "git_revision",
    "json_safe",
    "records_to_parquet",
]

SCHEMA_VERSION = 1


class StoreVersionError(RuntimeError):
    """The directory was written by an incompatible version or for another sweep."""


class StoreWriteError(RuntimeError):
    """The store cannot be written (disk full, read-only directory, no permission)."""


class StoreCorruptError(RuntimeError):
    """A group file of the store does not parse (a resume moves it aside and reruns it)."""


def _unlink(path: Path) -> None:
    if not path.exists():  # nor its folder (the write that follows names that)
        return
    try:
        path.unlink()
    except OSError as exc:
        raise StoreWriteError(f"cannot remove {path}: {exc.strerror or exc}") from None


class SweepSetError(ValueError):
    """Sweep directories that cannot be read as one (another suite, a cell twice)."""


def atomic_write(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` whole or not at all (:func:`columna_gym.files.atomic_write`);
    :class:`StoreWriteError` naming the path when it cannot be written."""
    try:
        files.atomic_write(path, data)
    except OSError as exc:
        raise StoreWriteError(f"cannot write {path}: {exc.strerror or exc}") from None


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, tuple):
        return list(o)
    raise TypeError(type(o).__name__)


def json_safe(o):
    """JSON has no inf/NaN: store them as strings and read them back."""
    if isinstance(o, float) and not math.isfinite(o):
        return str(o)
    if isinstance(o, dict):
        return {k: json_safe(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [json_safe(v) for v in o]
    return o


def _revive(o):
    if isinstance(o, str) and o in ("inf", "-inf", "nan"):
        return float(o)
    if isinstance(o, dict):
        return {k: _revive(v) for k, v in o.items()}
    if isinstance(o, list):
        return [_revive(v) for v in o]
    return o


def git_revision() -> str:
    """The checkout's commit (with ``+dirty`` when it has changes), or ``unknown``."""
    import subprocess

    here = Path(__file__).resolve().parent
    try:
        rev = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=here,
            capture_output=True,
            text=True,
            timeout=5,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return (rev + ("+dirty" if dirty else "")) if rev else "unknown"


class Store:
    """A sweep directory. ``open`` creates it or checks it matches the sweep being run."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        self.groups_dir = self.root / "groups"

    @classmethod
    def open(cls, root: str | Path, *, sweep: dict, same=lambda s: s) -> Store:
        """The store at ``root`` for ``sweep`` (created, or resumed where its manifest holds
        that sweep; ``same``: the one spelling both identities are compared in)."""
        st = cls(root)
        man = st.root / "manifest.json"
        if man.exists():
            old = st.manifest()
            if old.get("schema_version") != SCHEMA_VERSION:
                raise StoreVersionError(
                    f"{st.root} was written with store schema {old.get('schema_version')!r}, "
                    f"this version reads {SCHEMA_VERSION}: use another --out (nothing was "
                    "overwritten)"
                )
            if old.get("sweep") is None or same(old["sweep"]) != same(sweep):
                raise StoreVersionError(
                    f"{st.root} holds another sweep ({old.get('sweep')}); use another --out "
                    "(nothing was overwritten)"
                )
        try:  # (again, when a resumed sweep's groups/ was removed)
            st.groups_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise StoreWriteError(f"cannot write {st.groups_dir}: {exc.strerror}") from None
        if not man.exists():
            from .work import package_versions

            atomic_write(
                man,
                json.dumps(
                    {
                        "schema_version": SCHEMA_VERSION,
                        "created_at": datetime.now(UTC).isoformat(),
                        "versions": package_versions(),
                        "git_revision": git_revision(),
                        "sweep": sweep,
                    },
                    indent=1,
                ).encode(),
            )
        return st

    def manifest(self) -> dict:
        path = self.root / "manifest.json"
        if not path.exists():
            raise StoreVersionError(f"{self.root} is not a sweep directory (no manifest.json)")
        try:
            return json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise StoreVersionError(f"{path} is corrupt: {exc}") from None

    def done_ids(self) -> set[str]:
        """The groups stored whole (a corrupt group file is not done: see :meth:`scan`)."""
        return self.scan()[0]

    def scan(self) -> tuple[set[str], list[Path]]:
        """The groups stored whole, and the group files found unreadable, each moved aside
        to ``<name>.corrupt`` so that its group runs again."""
        if not self.groups_dir.exists():
            return set(), []
        done, corrupt = set(), []
        for p in sorted(self.groups_dir.glob("*.json")):
            bad = [f for f in (p, p.with_suffix(".npz")) if f.exists() and not _readable(f)]
            if not bad:
                done.add(p.stem)
                continue
            for f in bad if p in bad else [*bad, p]:  # the .json last: it marks done
                with contextlib.suppress(OSError):
                    os.replace(f, f.with_name(f.name + ".corrupt"))
            corrupt.extend(bad)
        return done, corrupt

    def commit(self, group_id: str, result: dict) -> None:
        """Trajectories first, then the records: the .json marks the group as done. A rerun
        takes the earlier records out first, so that a write failing between the two never
        pairs them with this run's trajectories (the group then runs again)."""
        traj = result.get("traj") or {}
        npz = self.groups_dir / f"{group_id}.npz"
        _unlink(self.groups_dir / f"{group_id}.json")
        if traj:
            arrays = {f"{arm}|{k}": v for arm, d in traj.items() for k, v in d.items()}
            atomic_write(npz, npz_bytes(arrays))
        else:  # a rerun without trajectories: an earlier run's would pass for this one's
            _unlink(npz)
        body = json.dumps(json_safe(result["records"]), default=_json_default)
        atomic_write(self.groups_dir / f"{group_id}.json", body.encode())

    def log_run(self, entry: dict) -> None:
        """Append one run of the sweep to ``runs.jsonl`` (fsync'd), on a line of its own
        (after a line an earlier run left torn: a full disk, a kill)."""
        path = self.root / "runs.jsonl"
        line = json.dumps(json_safe(entry), default=_json_default) + "\n"
        try:
            with open(path, "a+b") as fh:
                if fh.tell() and (fh.seek(-1, os.SEEK_END), fh.read(1))[1] != b"\n":
                    line = "\n" + line
                fh.write(line.encode())
                fh.flush()
                os.fsync(fh.fileno())
        except OSError as exc:
            raise StoreWriteError(f"cannot write {path}: {exc.strerror or exc}") from None

    def runs(self) -> list[dict]:
        """The sweep's runs, in order; a line left torn (a full disk, a kill mid-append) is
        skipped with a warning: it is the log of a run, not a result."""
        path = self.root / "runs.jsonl"
        if not path.exists():
            return []
        out = []
        for i, line in enumerate(path.read_text(errors="replace").splitlines()):
            if not line.strip():
                continue
            try:
                out.append(json.loads(line))
            except ValueError:
                logging.getLogger("columna.sweep").warning("%s:%d is torn: skipped", path, i + 1)
        return out

    def group_records(self, group_id: str) -> list[dict]:
        """The records of one stored group ([] when it is not stored)."""
        path = self.groups_dir / f"{group_id}.json"
        return _revive(json.loads(path.read_text())) if path.exists() else []

    def records(self) -> list[dict]:
        out = []
        self.manifest()  # a clear error for a non-sweep directory
        for p in sorted(self.groups_dir.glob("*.json")):
            try:
                out.extend(_revive(json.loads(p.read_text())))
            except ValueError as exc:  # a resume moves it aside and reruns its group
                raise StoreCorruptError(
                    f"{p} is corrupt ({exc}); `columna-bench run` with the sweep's arguments "
                    "moves it aside and reruns its group"
                ) from None
        return out

    def trajectory(self, group_id: str, scenario: str) -> dict[str, np.ndarray]:
        path = self.groups_dir / f"{group_id}.npz"
        with np.load(path) as z:
            return {k.split("|", 1)[1]: z[k] for k in z.files if k.startswith(scenario + "|")}

    def to_parquet(self, path: str | Path) -> Path:
        """The scalar columns of every record as a Parquet table."""
        return records_to_parquet(self.records(), path)


def _readable(path: Path) -> bool:
    """A group file that parses whole: the records' JSON, or the archive's directory."""
    try:
        if path.suffix == ".npz":
            with zipfile.ZipFile(path):  # a truncated archive has no central directory
                return True
        json.loads(path.read_bytes())
        return True
    except (OSError, ValueError, zipfile.BadZipFile):
        return False


def records_to_parquet(records: list[dict], path: str | Path) -> Path:
    """The scalar columns of ``records`` as a Parquet table."""
    import pandas as pd

    rows = [{k: v for k, v in r.items() if not isinstance(v, list | dict)} for r in records]
    path = Path(path)
    pd.DataFrame(rows).to_parquet(path)
    return path


def _comparable(sweep: dict) -> tuple:
    """What cells of two sweeps must share to be read as one: the suite, the conditions
    and the horizon. Seeds may differ (more seeds pool; a seed's cells are its own)."""
    return (
        sweep.get("suite"),
        tuple(sweep.get("conditions") or ()),
        sweep.get("horizon_min"),
    )


class SweepSet:
    """Several sweep directories of one suite read as one store, for a report over
    configurations run apart (a batched deterministic sweep and a long LLM one, say).

    Each directory keeps its own manifest; a set refuses directories of different suites,
    conditions or horizons (their cells would not be comparable) and a cell stored twice
    (it would be counted twice). ``manifest()`` gives the common sweep, the union of the
    configurations and, per directory, its git revision and package versions.
    """

    def __init__(self, roots) -> None:
        roots = [Path(r) for r in roots]
        if not roots:
            raise SweepSetError("a sweep set needs at least one directory")
        self.stores = [Store(r) for r in roots]
        self.root = roots[0]
        mans = [st.manifest() for st in self.stores]
        keys = {_comparable(m["sweep"]) for m in mans}
        if len(keys) > 1:
            listed = "; ".join(
                f"{st.root}: suite {m['sweep'].get('suite')!r}, conditions "
                f"{m['sweep'].get('conditions') or 'the suite default'}, horizon "
                f"{m['sweep'].get('horizon_min') or 'the protocol'}"
                for st, m in zip(self.stores, mans, strict=True)
            )
            raise SweepSetError(
                f"these sweeps are not of one suite, conditions and horizon: {listed}"
            )
        self._mans = mans

    def manifest(self) -> dict:
        first = self._mans[0]
        configs = [c for m in self._mans for c in m["sweep"].get("configs", [])]
        versions = {json.dumps(m.get("versions", {}), sort_keys=True) for m in self._mans}
        revisions = sorted({str(m.get("git_revision", "unknown")) for m in self._mans})
        return {
            **first,
            "sweep": {**first["sweep"], "configs": configs},
            "versions": first.get("versions", {}) if len(versions) == 1 else {},
            "git_revision": ", ".join(revisions),
            "directories": [
                {
                    "path": str(st.root),
                    "configs": m["sweep"].get("configs", []),
                    "git_revision": m.get("git_revision"),
                    "versions": m.get("versions", {}),
                }
                for st, m in zip(self.stores, self._mans, strict=True)
            ],
        }

    def runs(self) -> list[dict]:
        return [r for st in self.stores for r in st.runs()]

    def records(self) -> list[dict]:
        out: list[dict] = []
        where: dict[str, Path] = {}
        for st in self.stores:
            for r in st.records():
                cid = r["cell_id"]
                if cid in where:
                    raise SweepSetError(f"cell {cid} is stored in both {where[cid]} and {st.root}")
                where[cid] = st.root
                out.append(r)
        return out

    def trajectory(self, group_id: str, scenario: str) -> dict[str, np.ndarray]:
        for st in self.stores:
            if (st.groups_dir / f"{group_id}.npz").exists():
                return st.trajectory(group_id, scenario)
        raise FileNotFoundError(f"no trajectories of group {group_id} in {self.root} or the others")

    def to_parquet(self, path: str | Path) -> Path:
        return records_to_parquet(self.records(), path)
