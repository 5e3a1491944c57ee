"""`labrig study`: model sweeps over a cartesian grid of robot parameters, in chunks on any executor.

Each chunk (a few parameter sets, each a full sweep) is one task. The calling process is the one writer: it
persists every finished chunk next to `--out` (`<out>.parts/`), so an interrupted study restarted with the same
command runs only the chunks that are missing. Chunks depend only on the study, never on the executor, so a
cluster run gives the same numbers as a local one.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from collections.abc import Callable, Sequence
from concurrent.futures import Executor, as_completed
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from pydantic import BaseModel, Field

from labrig.atomic import write_text_atomic
from labrig.errors import ConfigError

#: Frequency points per chunk (about a second of fast-engine work): coarse enough to amortise scheduling,
#: fine enough that two workers share the load and a lost worker costs little.
POINTS_PER_CHUNK = 2000
#: A default chunking aims at this many chunks at least, so progress (and its ETA) moves from the start.
TARGET_CHUNKS = 50
#: CPU seconds per frequency point of the 2-ms transient protocol (docs/model.md: 0.277 ms wall per frequency
#: on 2 workers); the steady protocol's bound scales it by max_duration_s / duration_s.
CPU_S_PER_POINT = 0.55e-3
#: Bytes per row of the tidy table (set, parameters, frequency, speed, status).
BYTES_PER_ROW = 70
#: A study estimated above either of these is refused unless confirmed (--yes).
CONFIRM_ABOVE_S = 600.0
CONFIRM_ABOVE_ROWS = 5_000_000
PARTS_SUFFIX = ".parts"
SPEC_FILE = "study.json"


class Vary(BaseModel):
    """One varied profile field and its values (profile units: SI, angles in radians)."""

    name: str
    values: list[float] = Field(min_length=1)


class StudySpec(BaseModel):
    """Everything that decides a study's numbers; stored in `<out>.parts/study.json` to guard resumes."""

    robot: str
    sets: list[str] = []
    vary: list[Vary] = Field(min_length=1)
    freq_hz: list[float] = Field(min_length=1)
    volts: float
    normal: str = "signed"
    steady: bool = False
    duration_s: float = 2e-3
    window_s: float = 1e-3
    max_duration_s: float = 0.1
    chunk: int = Field(0, ge=0, description="parameter sets per chunk; 0: sized from POINTS_PER_CHUNK")

    @property
    def n_sets(self) -> int:
        return math.prod(len(v.values) for v in self.vary)

    @property
    def sets_per_chunk(self) -> int:
        return self.chunk or default_chunk(self.n_sets, len(self.freq_hz))

    def grid(self) -> list[tuple[float, ...]]:
        """The parameter sets, first varied parameter slowest."""
        return list(itertools.product(*(v.values for v in self.vary)))

    def digest(self) -> str:
        return hashlib.sha256(self.model_dump_json().encode()).hexdigest()[:16]


def default_chunk(n_sets: int, n_freq: int) -> int:
    """Parameter sets per chunk: about `POINTS_PER_CHUNK` points, fewer where that would leave under
    `TARGET_CHUNKS` chunks (a small study still shows progress)."""
    return max(1, min(POINTS_PER_CHUNK // max(1, n_freq), math.ceil(n_sets / TARGET_CHUNKS)))


@dataclass(frozen=True)
class StudyEstimate:
    """What a study will cost, told before it starts."""

    sets: int
    points: int
    chunks: int
    cpu_s: float
    wall_s: float
    out_bytes: int

    @property
    def needs_confirmation(self) -> bool:
        return self.wall_s > CONFIRM_ABOVE_S or self.points > CONFIRM_ABOVE_ROWS

    def describe(self) -> str:
        return (f"{self.sets:,} parameter sets × {self.points // max(1, self.sets):,} frequencies = "
                f"{self.points:,} model runs in {self.chunks:,} chunks: about {_duration(self.wall_s)} "
                f"({_duration(self.cpu_s)} of CPU) and {self.out_bytes / 2**20:,.0f} MiB of tables")


def estimate_study(spec: StudySpec, processes: int) -> StudyEstimate:
    """Size and time of `spec` on `processes` workers, from `CPU_S_PER_POINT` (an estimate, not a promise)."""
    sets = spec.n_sets
    points = sets * len(spec.freq_hz)
    per_point = CPU_S_PER_POINT * (spec.max_duration_s / spec.duration_s if spec.steady else 1.0)
    cpu = points * per_point
    chunks = -(-sets // spec.sets_per_chunk)
    return StudyEstimate(sets=sets, points=points, chunks=chunks, cpu_s=cpu,
                         wall_s=cpu / max(1, min(processes, chunks)), out_bytes=points * BYTES_PER_ROW)


def _duration(seconds: float) -> str:
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


def stop_pool(executor: Executor | None) -> None:
    """Stop a local process pool now: queued chunks cancelled, running workers terminated (their chunks are
    simply not written; a restart computes them). Another executor (a Dask client's) is left alone: its
    futures may be shared with a restart (Dask keys tasks by their inputs), and its cluster ends with its block."""
    from concurrent.futures import ProcessPoolExecutor

    if not isinstance(executor, ProcessPoolExecutor):
        return
    processes = list((getattr(executor, "_processes", None) or {}).values())
    executor.shutdown(wait=False, cancel_futures=True)
    for process in processes:  # ProcessPoolExecutor has no public way to stop a running task
        if process.is_alive():
            process.terminate()
    for process in processes:
        process.join(2.0)
        if process.is_alive():
            process.kill()
            process.join(2.0)
    try:  # the pool's manager thread ends here, not in the interpreter's exit hook (a traceback there, under load)
        executor.shutdown(wait=True)
    except Exception:  # noqa: BLE001 - a pool whose workers were just killed may report itself broken
        pass


def _worker_init() -> None:
    """In each study worker: Ctrl-C at the terminal is the parent's to handle (it stops the pool), and on Linux
    the worker dies with its parent, so a killed study leaves no orphan computing at 100 % CPU."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def study_pool(processes: int) -> Callable[[], Executor | None]:
    """The study's local pool (None below 2 processes: work in this process), with `_worker_init`."""
    from labrig.executor import spawn_pool

    def make() -> Executor | None:
        return spawn_pool(processes, initializer=_worker_init) if processes >= 2 else None
    return make


def parse_vary(text: str) -> Vary:
    """`name=LO:HI:COUNT` (COUNT evenly spaced values) or `name=V1,V2,...`; theta0 takes `deg` or `rad`."""
    from labrig.robot import RobotProfile, parse_angle

    name, sep, raw = text.partition("=")
    name = name.strip()
    if not sep or not name or not raw.strip():
        raise ConfigError(f"cannot read --vary {text!r}", "write name=LO:HI:COUNT or name=V1,V2, e.g. kappa=20:30:11")
    if name not in RobotProfile.model_fields or name in ("name", "description", "provenance", "legs"):
        raise ConfigError(f"--vary {text}: {name!r} is not a numeric robot field",
                          "vary e.g. kappa, mu_k, mu_s, damping, theta0 (see labrig model info)")
    number = (lambda s: parse_angle(s.strip() if s.strip()[-1].isalpha() else s.strip() + " rad")) \
        if name == "theta0" else float
    try:
        parts = raw.split(":")
        if len(parts) == 3:
            if not parts[2].strip().isdigit():
                raise ValueError(f"COUNT {parts[2].strip()!r} is not a whole number")
            count = int(parts[2])
            if count < 1:
                raise ValueError("COUNT must be at least 1")
            values = list(np.linspace(number(parts[0]), number(parts[1]), count))
        elif len(parts) == 1:
            values = [number(v) for v in raw.split(",")]
        else:
            raise ValueError("expected LO:HI:COUNT")
    except (ValueError, IndexError) as exc:
        raise ConfigError(f"cannot read --vary {text!r} ({exc})",
                          "write name=LO:HI:COUNT or name=V1,V2, e.g. kappa=20:30:11") from None
    if not all(math.isfinite(v) for v in values):
        raise ConfigError(f"--vary {text!r} has a value that is not finite", "give finite numbers")
    return Vary(name=name, values=[float(v) for v in values])


def _override(name: str, value: float) -> str:
    return f"{name}={value!r} rad" if name == "theta0" else f"{name}={value!r}"


def build_inputs(spec: StudySpec) -> tuple[list, list[float]]:
    """Model parameters and drive amplitude of every parameter set, validated before any work starts."""
    from labrig.robot import robot_variants

    names = [v.name for v in spec.vary]
    if len(set(names)) != len(names):
        raise ConfigError(f"a parameter is varied twice ({', '.join(names)})", "give each --vary name once")
    profiles = robot_variants(spec.robot, ([*spec.sets, *(_override(n, v) for n, v in zip(names, values, strict=True))]
                                           for values in spec.grid()))
    return [p.params for p in profiles], [p.amplitude_for(spec.volts) for p in profiles]


def study_chunk(params: Sequence, amplitudes: Sequence[float], freqs: np.ndarray,
                protocol: dict) -> tuple[np.ndarray, list[list[str]]]:
    """Speeds (mm/s) and statuses of several parameter sets' sweeps, in this process (no nested pools)."""
    from labrig.analysis.model import steady_sweep, sweep_details
    from labrig.analysis.model.sweeps import STATUS_TEXT

    speeds, statuses = [], []
    for p, amplitude in zip(params, amplitudes, strict=True):
        if protocol["steady"]:
            steady = steady_sweep(p, freqs, amplitude, max_duration=protocol["max_duration_s"],
                                  normal=protocol["normal"], processes=1)
            status, speed = [str(s) for s in steady.status], steady.speed
        else:
            transient = sweep_details(p, freqs, amplitude, protocol["duration_s"], protocol["window_s"],
                                      protocol["normal"], processes=1)
            status, speed = [STATUS_TEXT.get(int(s), str(s)) for s in transient.status], transient.speed
        speeds.append(speed * 1e3)
        statuses.append(status)
    return np.vstack(speeds), statuses


def _chunk_frame(spec: StudySpec, first: int, values: list[tuple[float, ...]], speeds: np.ndarray,
                 statuses: list[list[str]]) -> pd.DataFrame:
    """Tidy rows of one chunk: set index, varied parameters, freq_hz, speed_mm_s, status."""
    freqs = np.asarray(spec.freq_hz)
    n_sets, n_freq = speeds.shape
    columns = {"set": np.repeat(np.arange(first, first + n_sets), n_freq),
               **{vary.name: np.repeat([v[i] for v in values], n_freq) for i, vary in enumerate(spec.vary)},
               "freq_hz": np.tile(freqs, n_sets), "speed_mm_s": speeds.ravel(),
               "status": [s for row in statuses for s in row]}
    return pd.DataFrame(columns)


@dataclass(frozen=True)
class StudyResult:
    table: pd.DataFrame
    summary: pd.DataFrame
    chunks: int
    ran: int  # chunks computed in this run (the others were found on disk)


class _Parts:
    """`<out>.parts/`: the spec and one CSV per finished chunk, written atomically by the caller alone."""

    def __init__(self, out: Path, spec: StudySpec) -> None:
        self.root = out.with_name(out.name + PARTS_SUFFIX)
        self.spec = spec
        stored = self.root / SPEC_FILE
        if stored.is_file():
            if json.loads(stored.read_text()) != json.loads(spec.model_dump_json()):
                raise ConfigError(f"{self.root} holds the chunks of a different study",
                                  "give another --out, or delete that folder to start this study afresh")
        else:
            self.root.mkdir(parents=True, exist_ok=True)
            write_text_atomic(stored, spec.model_dump_json(indent=2))

    def path(self, index: int) -> Path:
        return self.root / f"chunk-{index:05d}.csv"

    def done(self, index: int) -> bool:
        return self.path(index).is_file()

    def write(self, index: int, frame: pd.DataFrame) -> None:
        write_text_atomic(self.path(index), frame.to_csv(index=False))

    def read(self, index: int) -> pd.DataFrame:
        return read_table(self.path(index))


def run_study(spec: StudySpec, out: Path, executor: Executor | None = None,
              on_chunk: Callable[[int, int], None] | None = None) -> StudyResult:
    """Run the missing chunks of `spec` on `executor` (None: here), persist each, and write the tables.

    `on_chunk(done, total)` is called after every chunk is on disk (progress). Writes `out` (tidy table) and
    `<out stem>.summary.csv`.
    """
    params, amplitudes = build_inputs(spec)
    values = spec.grid()
    parts = _Parts(out, spec)
    size = spec.sets_per_chunk
    starts = list(range(0, len(values), size))
    todo = [i for i, _ in enumerate(starts) if not parts.done(i)]
    freqs = np.asarray(spec.freq_hz, dtype=float)
    protocol = spec.model_dump(include={"steady", "normal", "duration_s", "window_s", "max_duration_s"})
    args = {i: (params[s:s + size], amplitudes[s:s + size], freqs, protocol) for i, s in enumerate(starts)}
    finished = len(starts) - len(todo)
    if on_chunk is not None:
        on_chunk(finished, len(starts))

    computed: dict[int, pd.DataFrame] = {}

    def store(i: int, result: tuple[np.ndarray, list[list[str]]]) -> None:
        nonlocal finished
        s = starts[i]
        computed[i] = _chunk_frame(spec, s, values[s:s + size], *result)
        parts.write(i, computed[i])
        finished += 1
        if on_chunk is not None:
            on_chunk(finished, len(starts))

    if executor is None:
        for i in todo:
            store(i, study_chunk(*args[i]))
    else:
        futures = {executor.submit(study_chunk, *args[i]): i for i in todo}
        try:
            for future in as_completed(futures):
                store(futures[future], future.result())
        except BaseException:  # Ctrl-C, SIGTERM, a failed chunk: stop the workers now, keep what is on disk
            stop_pool(executor)
            raise
    table = pd.concat([computed[i] if i in computed else parts.read(i) for i in range(len(starts))],
                      ignore_index=True)
    summary = summarise(table, [v.name for v in spec.vary])
    write_text_atomic(out, table.to_csv(index=False))
    write_text_atomic(summary_path(out), summary.to_csv(index=False))
    return StudyResult(table, summary, len(starts), len(todo))


def summary_path(out: Path) -> Path:
    return out.with_name(out.stem + ".summary.csv")


def _band(freqs: np.ndarray, speeds: np.ndarray, peak: int, sign: float) -> tuple[float, float]:
    """Edges of the contiguous run of frequencies around `peak` whose speed has the peak's sign."""
    moving = np.isfinite(speeds) & (sign * speeds > 0)
    lo = hi = peak
    while lo > 0 and moving[lo - 1]:
        lo -= 1
    while hi < len(speeds) - 1 and moving[hi + 1]:
        hi += 1
    return float(freqs[lo]), float(freqs[hi])


def _summary_row(group: pd.DataFrame) -> dict[str, float]:
    freqs = group["freq_hz"].to_numpy(float)
    speeds = group["speed_mm_s"].to_numpy(float)
    row: dict[str, float] = {"points_ok": int(np.isfinite(speeds).sum())}
    for label, sign in (("fwd", 1.0), ("bwd", -1.0)):
        moving = np.isfinite(speeds) & (sign * speeds > 0)
        if not moving.any():
            row.update({f"{label}_peak_hz": math.nan, f"{label}_peak_mm_s": math.nan,
                        f"{label}_band_lo_hz": math.nan, f"{label}_band_hi_hz": math.nan})
            continue
        peak = int(np.argmax(np.where(moving, sign * speeds, -np.inf)))
        lo, hi = _band(freqs, speeds, peak, sign)
        row.update({f"{label}_peak_hz": float(freqs[peak]), f"{label}_peak_mm_s": float(speeds[peak]),
                    f"{label}_band_lo_hz": lo, f"{label}_band_hi_hz": hi})
    return row


def summarise(table: pd.DataFrame, varied: list[str]) -> pd.DataFrame:
    """Per parameter set: forward/backward peak frequency and speed, and the edges of the band around each peak."""
    rows = []
    for _, group in table.groupby("set", sort=True):
        first = group.iloc[0]
        rows.append({"set": int(first["set"]), **{name: float(first[name]) for name in varied},
                     **_summary_row(group)})
    return pd.DataFrame(rows)


def read_table(path: Path) -> pd.DataFrame:
    """A study table as written, floats round-tripped exactly."""
    return pd.read_csv(path, keep_default_na=False, na_values=[""], dtype={"status": str})
