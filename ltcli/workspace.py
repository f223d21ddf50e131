"""Versioned artifact workspace: the contract between stages.

Layout: ``<workspace>/<stage>/<version>/manifest.json`` + payload, ``version`` = ``v001``, ``v002``…
Stages meet only through artifacts on disk. API used by every stage (``stages/*.py``)::

    ws = Workspace(Path("runs/lego"))
    dataset = ws.resolve_input("dataset", spec=None)     # latest current; or "dataset/v002" / "v002"
    with ws.open_run("visibility", params={...}, inputs={"dataset": dataset}, force=False) as run:
        if run.cached is not None:          # same params + same input digests (+ same sources)
            return run.cached
        ...write payload files under run.dir...   (a temp folder inside the workspace)
        run.metrics["rays_per_s"] = 1.2e7
        with run.timer("trace"):            # manifest timings["trace"] = seconds
            ...
    art = run.artifact                      # committed on exit: manifest written, folder renamed

Guarantees:

- **Atomic**: payload goes to ``<stage>/.tmp-<id>/``; the manifest is written last and the folder is
  renamed to its version only then. An exception (or a kill) never leaves a folder that looks complete;
  leftover temp folders are removed by the next run of that stage.
- **Locked**: ``<stage>/.lock`` (pid, host, start time) keeps a second run of the same stage out with
  a one-line ``LtraceError``; a lock whose process is gone is stale and taken over.
- **Cached**: a run whose params, input digests and ``sources`` (digests of things outside the
  workspace, e.g. a dataset folder) equal an existing artifact's returns that artifact.
- **Stale detection**: an artifact is *stale* when an input is missing, was modified (digest differs),
  is itself stale or superseded; it is *superseded* when a newer version of the same stage was made
  with the same params from the same upstream versions (a ``--force`` rerun, or a re-ingest of a
  changed source). Versions made with different params, or from other upstream versions (factors of
  two visibility versions), live side by side and are all current; ``--from`` picks one, default the newest
  current one.
- **Validated**: every manifest is checked against ``schemas/artifact.v1.json`` (the envelope) and
  ``schemas/<stage>.v<N>.json`` on write and on read; an unknown stage or newer schema version is a
  one-line error naming both versions.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import hashlib
import json
import os
import platform
import re
import shutil
import socket
import sys
import time
import uuid
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any, Iterator

import jsonschema

from ltcli.errors import LtraceError

SCHEMA_DIR = Path(__file__).resolve().parent.parent / "schemas"
#: the manifest schema version this ltrace writes (and the newest it reads), per stage
SCHEMA_VERSION = 1
#: stages in pipeline order, with the stages they normally read (for ``ltrace status``)
STAGES: dict[str, tuple[str, ...]] = {
    "dataset": (),
    "surface": ("dataset",),
    "mesh": ("surface",),
    "visibility": ("dataset", "surface", "mesh"),
    "factors": ("dataset", "visibility"),
    "relight": ("factors",),
    "eval": ("dataset", "surface", "mesh", "visibility", "factors", "relight"),
}
#: the metrics ``ltrace status`` and ``ltrace run`` show per stage (when present)
KEY_METRICS: dict[str, tuple[str, ...]] = {
    "dataset": ("views", "width", "height", "normalization"),
    "surface": ("test_psnr", "test_ssim", "iters", "wall_s"),
    "mesh": ("chamfer_l1_pct", "normal_consistency", "fscore", "faces"),
    "visibility": ("method", "rays", "rays_per_s", "mean_visibility"),
    "factors": ("brdf_model", "albedo_psnr_aligned", "rerender_psnr", "light_corr"),
    "relight": ("seconds_per_view", "hit_pixels"),
    "eval": ("records",),
}
WORKSPACE_MARKER = ".ltrace-workspace"
_VERSION_RE = re.compile(r"^v(\d{3,})$")


def runs_root() -> Path:
    """Folder that holds workspaces made from dataset folders (``$LTRACE_RUNS`` or ``./runs``)."""
    return Path(os.environ.get("LTRACE_RUNS", "runs"))


def sha256_file(path: Path, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def canonical(obj: Any) -> Any:
    """JSON-normal form (tuples -> lists, Paths -> str, keys sorted on dump) used for cache keys."""
    return json.loads(json.dumps(obj, sort_keys=True, default=str))


def digest(obj: Any) -> str:
    """16 hex digits of the sha256 of ``obj``'s JSON in :func:`canonical` form (configs as cache sources)."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


def library_versions() -> dict[str, str]:
    """Versions of the libraries that shape results, for the manifest."""
    from ltcli import __version__

    out = {"ltrace": __version__, "python": platform.python_version()}
    for name in ("numpy", "torch", "mitsuba", "numba", "trimesh", "skimage", "OpenImageIO", "OpenEXR"):
        mod = sys.modules.get(name)
        if mod is not None:
            out[name] = str(getattr(mod, "__version__", "unknown"))
    return out


def device_info() -> tuple[str, int]:
    """(device description, CPU threads in use) without importing torch if it is not loaded."""
    torch = sys.modules.get("torch")
    if torch is not None and torch.cuda.is_available():
        return f"cuda:{torch.cuda.current_device()} ({torch.cuda.get_device_name()})", torch.get_num_threads()
    threads = torch.get_num_threads() if torch is not None else (os.cpu_count() or 1)
    return f"cpu ({platform.processor() or platform.machine()})", threads


@lru_cache(maxsize=None)
def _schema(name: str) -> dict:
    path = SCHEMA_DIR / name
    if not path.exists():
        raise LtraceError(f"no schema {path.name} in {SCHEMA_DIR}")
    return json.loads(path.read_text())


def validate_manifest(manifest: dict, where: str) -> None:
    """Check a manifest against the envelope and its stage schema; one-line error otherwise."""
    sch = manifest.get("schema") if isinstance(manifest, dict) else None
    if not isinstance(sch, dict) or not isinstance(sch.get("id"), str) or not isinstance(sch.get("version"), int):
        raise LtraceError(f"{where}: not an ltrace manifest (no schema id/version)")
    stage = sch["id"].removeprefix("ltrace/")
    if stage not in STAGES:
        raise LtraceError(f"{where}: unknown artifact schema {sch['id']!r}")
    if sch["version"] > SCHEMA_VERSION:
        raise LtraceError(
            f"{where}: manifest schema {sch['id']} v{sch['version']} is newer than this ltrace reads "
            f"(v{SCHEMA_VERSION}); upgrade ltrace"
        )
    for name in ("artifact.v1.json", f"{stage}.v{sch['version']}.json"):
        try:
            jsonschema.validate(manifest, _schema(name))
        except jsonschema.ValidationError as exc:
            loc = "/".join(str(p) for p in exc.absolute_path) or "(top)"
            raise LtraceError(f"{where}: manifest invalid against {name} at {loc}: {exc.message}") from None


@dataclass(frozen=True)
class Artifact:
    """One committed artifact folder and its (validated) manifest."""

    path: Path
    manifest: dict

    @staticmethod
    def load(path: Path) -> "Artifact":
        mpath = path / "manifest.json"
        try:
            manifest = json.loads(mpath.read_text())
        except FileNotFoundError:
            raise LtraceError(f"{path}: no manifest.json (not a complete artifact)") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise LtraceError(f"{mpath}: unreadable manifest ({exc.__class__.__name__})") from None
        validate_manifest(manifest, str(mpath))
        return Artifact(path=path, manifest=manifest)

    @property
    def stage(self) -> str:
        return self.manifest["stage"]

    @property
    def version(self) -> str:
        return self.manifest["version"]

    @property
    def ref(self) -> str:
        return f"{self.stage}/{self.version}"

    @property
    def digest(self) -> str:
        return "sha256:" + sha256_file(self.path / "manifest.json")

    @property
    def params(self) -> dict:
        return self.manifest["params"]

    @property
    def metrics(self) -> dict:
        return self.manifest["metrics"]

    @property
    def inputs(self) -> dict[str, dict]:
        return self.manifest["inputs"]

    def file(self, rel: str) -> Path:
        """Path of a payload file; one-line error when it is missing."""
        p = self.path / rel
        if not p.exists():
            raise LtraceError(f"{self.ref}: missing payload file {rel}")
        return p


@dataclass
class Run:
    """A stage run in progress (see ``Workspace.open_run``)."""

    stage: str
    dir: Path
    cached: Artifact | None = None
    metrics: dict[str, Any] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)
    artifact: Artifact | None = None

    @contextlib.contextmanager
    def timer(self, name: str) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.timings[name] = self.timings.get(name, 0.0) + time.perf_counter() - t0


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class Workspace:
    """A folder of versioned artifacts for one scene."""

    def __init__(self, root: Path | str):
        self.root = Path(root)
        if self.root.exists() and not self.root.is_dir():
            raise LtraceError(f"workspace {self.root} is a file, not a folder")

    # ------------------------------------------------------------------ discovery
    @staticmethod
    def is_workspace(path: Path) -> bool:
        return (Path(path) / WORKSPACE_MARKER).exists()

    def versions(self, stage: str) -> list[Artifact]:
        """Committed artifacts of a stage, oldest first (temp folders and broken ones skipped)."""
        d = self.root / stage
        if not d.is_dir():
            return []
        out = []
        for child in sorted(d.iterdir(), key=lambda p: (len(p.name), p.name)):
            if _VERSION_RE.match(child.name) and (child / "manifest.json").exists():
                out.append(Artifact.load(child))
        return out

    def get(self, stage: str, version: str) -> Artifact:
        path = self.root / stage / version
        if not (path / "manifest.json").exists():
            raise LtraceError(f"no artifact {stage}/{version} in workspace {self.root}")
        return Artifact.load(path)

    def state(self, art: Artifact) -> str:
        """'current', 'stale' (an input is missing, modified, stale or superseded) or 'superseded'."""
        return self._state(art, {})

    def _state(self, art: Artifact, memo: dict[str, str]) -> str:
        if art.ref in memo:
            return memo[art.ref]
        state = "current"
        for ref in art.inputs.values():
            stage, version = ref["ref"].split("/")
            try:
                up = self.get(stage, version)
            except LtraceError:
                state = "stale"
                break
            if up.digest != ref["digest"] or self._state(up, memo) != "current":
                state = "stale"
                break
        if state == "current" and self._superseded(art):
            state = "superseded"
        memo[art.ref] = state
        return state

    def _superseded(self, art: Artifact) -> bool:
        """A newer version with the same params made from the same upstream versions (a --force
        rerun, a re-ingest); one made from other upstream versions (factors of another
        visibility version) lives side by side."""
        key = canonical(art.params)
        refs = sorted(r["ref"] for r in art.inputs.values())
        return any(
            _version_num(o.version) > _version_num(art.version) and canonical(o.params) == key
            and sorted(r["ref"] for r in o.inputs.values()) == refs
            for o in self.versions(art.stage)
        )

    def latest_current(self, stage: str) -> Artifact | None:
        for art in reversed(self.versions(stage)):
            if self.state(art) == "current":
                return art
        return None

    def resolve_input(self, stage: str, spec: str | None = None) -> Artifact:
        """The artifact named by ``--from`` (``stage/vNNN`` or ``vNNN``), default the newest current."""
        if spec:
            st, _, ver = spec.rpartition("/")
            if st and st != stage:
                raise LtraceError(f"--from {spec}: expected a {stage} artifact")
            return self.get(stage, ver)
        art = self.latest_current(stage)
        if art is None:
            raise LtraceError(f"no current {stage} artifact in workspace {self.root}")
        return art

    # ------------------------------------------------------------------ writing
    def ensure(self) -> None:
        self.root.mkdir(parents=True, exist_ok=True)
        marker = self.root / WORKSPACE_MARKER
        if not marker.exists():
            marker.write_text("ltrace workspace\n")

    @contextlib.contextmanager
    def _lock(self, stage: str) -> Iterator[None]:
        d = self.root / stage
        d.mkdir(parents=True, exist_ok=True)
        lock = d / ".lock"
        me = {"pid": os.getpid(), "host": socket.gethostname(), "started": _now()}
        for _ in range(2):
            try:
                fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                try:
                    other = json.loads(lock.read_text())
                except (OSError, json.JSONDecodeError):
                    other = {}
                same_host = other.get("host") == me["host"]
                if same_host and isinstance(other.get("pid"), int) and not _pid_alive(other["pid"]):
                    lock.unlink(missing_ok=True)  # the holder died: stale lock
                    continue
                raise LtraceError(
                    f"another ltrace run (pid {other.get('pid', '?')} on {other.get('host', '?')}, started "
                    f"{other.get('started', '?')}) is writing {stage} in {self.root}; wait for it "
                    f"(or delete {lock} if that run is gone)"
                ) from None
            with os.fdopen(fd, "w") as f:
                json.dump(me, f)
            break
        try:
            yield
        finally:
            lock.unlink(missing_ok=True)

    def find_cached(self, stage: str, params: dict, inputs: dict[str, Artifact], sources: dict) -> Artifact | None:
        key = (canonical(params), {k: a.digest for k, a in inputs.items()}, canonical(sources))
        for art in reversed(self.versions(stage)):
            have = (
                canonical(art.params),
                {k: v["digest"] for k, v in art.inputs.items()},
                canonical(art.manifest.get("sources", {})),
            )
            if have == key and self.state(art) != "stale":
                return art
        return None

    @contextlib.contextmanager
    def open_run(
        self,
        stage: str,
        params: dict,
        inputs: dict[str, Artifact] | None = None,
        *,
        sources: dict | None = None,
        force: bool = False,
    ) -> Iterator[Run]:
        """Run a stage into a new version (or hit the cache); see the module docstring."""
        if stage not in STAGES:
            raise LtraceError(f"unknown stage {stage!r}")
        inputs = inputs or {}
        sources = sources or {}
        self.ensure()
        with self._lock(stage):
            stage_dir = self.root / stage
            for leftover in stage_dir.glob(".tmp-*"):  # from killed runs; we hold the lock
                shutil.rmtree(leftover, ignore_errors=True)
            cached = None if force else self.find_cached(stage, params, inputs, sources)
            if cached is not None:
                yield Run(stage=stage, dir=cached.path, cached=cached, artifact=cached)
                return
            tmp = stage_dir / f".tmp-{uuid.uuid4().hex[:12]}"
            tmp.mkdir()
            run = Run(stage=stage, dir=tmp)
            t0 = time.perf_counter()
            try:
                yield run
                if run.cached is not None:  # the body decided on a cache hit itself
                    shutil.rmtree(tmp, ignore_errors=True)
                    return
                run.timings["total"] = time.perf_counter() - t0
                run.artifact = self._commit(stage, tmp, params, inputs, sources, run)
            except BaseException:
                shutil.rmtree(tmp, ignore_errors=True)
                raise

    def _commit(self, stage: str, tmp: Path, params: dict, inputs: dict[str, Artifact],
                sources: dict, run: Run) -> Artifact:
        nums = [_version_num(a.version) for a in self.versions(stage)]
        version = f"v{(max(nums) + 1) if nums else 1:03d}"
        outputs = [
            {"path": p.relative_to(tmp).as_posix(), "size": p.stat().st_size, "sha256": sha256_file(p)}
            for p in sorted(tmp.rglob("*")) if p.is_file()
        ]
        device, threads = device_info()
        manifest = {
            "schema": {"id": f"ltrace/{stage}", "version": SCHEMA_VERSION},
            "stage": stage,
            "version": version,
            "created": _now(),
            "params": canonical(params),
            "inputs": {k: {"ref": a.ref, "digest": a.digest} for k, a in inputs.items()},
            "sources": canonical(sources),
            "outputs": outputs,
            "metrics": canonical(run.metrics),
            "timings": {k: round(v, 4) for k, v in run.timings.items()},
            "libraries": library_versions(),
            "device": device,
            "threads": threads,
        }
        validate_manifest(manifest, f"{stage}/{version} (being written)")
        (tmp / "manifest.json").write_text(json.dumps(manifest, indent=2, allow_nan=False) + "\n")
        final = self.root / stage / version
        os.rename(tmp, final)
        return Artifact(path=final, manifest=manifest)

    # ------------------------------------------------------------------ status
    def status(self) -> list[dict]:
        """One record per artifact version (and one per missing stage), pipeline order."""
        rows = []
        memo: dict[str, str] = {}
        for stage in STAGES:
            arts = self.versions(stage)
            if not arts:
                rows.append({"stage": stage, "version": None, "state": "missing"})
            for art in arts:
                rows.append({
                    "stage": stage,
                    "version": art.version,
                    "state": self._state(art, memo),
                    "created": art.manifest["created"],
                    "inputs": {k: v["ref"] for k, v in art.inputs.items()},
                    "metrics": art.metrics,
                    "wall_s": art.manifest["timings"].get("total"),
                })
        return rows


def key_metrics(stage: str, metrics: dict) -> dict:
    """The metrics of ``KEY_METRICS[stage]`` that ``metrics`` has, in that order."""
    return {k: metrics[k] for k in KEY_METRICS.get(stage, ()) if k in metrics}


def _version_num(version: str) -> int:
    m = _VERSION_RE.match(version)
    return int(m.group(1)) if m else -1


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


# ---------------------------------------------------------------------- current workspace
def current_file() -> Path:
    return runs_root() / ".current"


def set_current(ws: Workspace) -> None:
    """Remember ``ws`` as the workspace that commands without a target use."""
    f = current_file()
    f.parent.mkdir(parents=True, exist_ok=True)
    tmp = f.with_suffix(".tmp")
    tmp.write_text(str(ws.root.resolve()) + "\n")
    os.replace(tmp, f)


def get_current() -> Workspace:
    f = current_file()
    if not f.exists():
        raise LtraceError(
            f"no current workspace (none recorded in {f}); name one, e.g. `ltrace fit-surface data/lego`"
        )
    root = Path(f.read_text().strip())
    if not Workspace.is_workspace(root):
        raise LtraceError(f"the current workspace {root} (from {f}) no longer exists; name one explicitly")
    return Workspace(root)
