"""`labrig.open_session`: one session, read-only, as tables a notebook (and the report, and `sessions show`) use.

Every file is read through the session store's untrusted-file rules (docs/security.md): names checked, links
refused, the manifest and journal validated, damage reported in the same one line the CLI prints. Nothing is
ever written: tables are computed from the files on first use, cached, and handed out as copies.
"""

from __future__ import annotations

import io
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pandas as pd

from labrig.analysis.compare import RegionSet, SpeedCurve, aggregate_repeats, curve_from_model, detect_regions
from labrig.data.fits import FitData, fit_data
from labrig.data.tables import speeds_frame, steps_frame, summary_frame
from labrig.errors import SessionError
from labrig.session import paths
from labrig.session.find import DEFAULT_SESSIONS_DIR
from labrig.session.find import open_session as open_store
from labrig.session.manifest import Invocation, Provenance, SessionManifest, StepRecord
from labrig.session.store import Session

if TYPE_CHECKING:
    import xarray

    from labrig.bench_file import BenchConfig
    from labrig.plan import SweepPlan
    from labrig.robot import RobotProfile
    from labrig.session.summary import MeasuredPeaks

_MISSING = object()
_PEAK_COLUMNS = ("freq_hz", "freq_se_hz", "speed_mm_s", "speed_se_mm_s", "method", "n_points", "spacing_hz")


class SessionData:
    """A recorded session, read-only: manifest, journal, speeds and their statistics, predictions, fits, tracks.

    Made by `labrig.open_session`. `analysis` names a re-analysis (`labrig analyze`, under `analyses/<name>/`) whose
    speeds and tracks are used instead of the live analysis's.
    """

    def __init__(self, session: Session, analysis: str | None = None) -> None:
        self._session = session
        self._manifest = session.manifest
        self._analysis = analysis
        self._root = self._analysis_root(analysis)
        self._cache: dict[str, Any] = {}

    def __repr__(self) -> str:
        where = f", analysis {self._analysis!r}" if self._analysis else ""
        return (f"<SessionData {self.session_id}: {self.robot_name}, {self.status}, "
                f"{len(self._records())} of {self.plan.n_steps} steps{where}>")

    # ---- the manifest ---------------------------------------------------------------------------------------
    @property
    def path(self) -> Path:
        return self._session.path

    @property
    def session_id(self) -> str:
        return self._manifest.session_id

    @property
    def status(self) -> str:
        return self._manifest.status

    @property
    def robot_name(self) -> str:
        return self._manifest.robot_name

    @property
    def manifest(self) -> SessionManifest:
        """The whole `session.json`, validated (a copy: changing it changes nothing on disk)."""
        return self._manifest.model_copy(deep=True)

    @property
    def robot(self) -> RobotProfile:
        """The robot profile the session was recorded with, as stored in its manifest (overrides applied)."""
        from labrig.report.session_fit import session_profile

        return self._cached("robot", lambda: session_profile(self._session)).model_copy(deep=True)

    @property
    def bench(self) -> BenchConfig:
        return self._manifest.bench.model_copy(deep=True)

    @property
    def plan(self) -> SweepPlan:
        return self._manifest.plan.model_copy(deep=True)

    @property
    def invocations(self) -> list[Invocation]:
        """Every process that worked on the session (the run, then each resume), with its provenance."""
        return [inv.model_copy(deep=True) for inv in self._manifest.invocations]

    @property
    def provenance(self) -> Provenance | None:
        """Where and with what the session was recorded: the first invocation's provenance."""
        return self._manifest.invocations[0].provenance.model_copy(deep=True) if self._manifest.invocations else None

    @property
    def analysis(self) -> str | None:
        """The re-analysis whose speeds and tracks are used (None: the live analysis of the sweep)."""
        return self._analysis

    @property
    def analyses(self) -> list[str]:
        """Names of the session's stored analyses (re-analyses and fits) under `analyses/`."""
        return list(self._cached("analyses", self._list_analyses))

    # ---- the journal and the speeds -------------------------------------------------------------------------
    @property
    def steps(self) -> pd.DataFrame:
        """The journal, one row per attempt (journal order); `in_force` marks the attempt that counts, `state` says
        why another does not ("voided": its video was damaged and the step recorded again; "shadowed")."""
        return self._cached("steps", lambda: steps_frame(self._session.attempts(), set(self._summaries()))).copy()

    @property
    def speeds(self) -> pd.DataFrame:
        """One row per analysed step: run, freq_hz, speed_mm_s, speed_se_mm_s (tracking-only standard error of
        that step), quality ('ok', 'warn', 'lost'), flags, and the rest of `speeds.csv`."""
        return self._cached("speeds", lambda: speeds_frame(self._speed_table(), self._summaries(),
                                                           self._has_track())).copy()

    @property
    def curve(self) -> SpeedCurve | None:
        """The repeats aggregated per frequency (`labrig.analysis.compare.aggregate_repeats`, as the report does);
        None while no step has a speed."""
        return self._cached("curve", self._aggregate)

    @property
    def summary(self) -> pd.DataFrame:
        """Per frequency: n (repeats with a speed), mean_mm_s, std_mm_s (scatter between repeats), sem_mm_s (the
        effective standard error the report's significance tests and fits use), tracking_se_mm_s, bar_mm_s (the
        error bar the report draws) and nominal_mm_s (the stored nominal prediction). `attrs` say what ± is."""
        table = self._cached("summary", lambda: summary_frame(self.curve, self._nominal_table()))
        copy = table.copy()
        copy.attrs = dict(table.attrs)
        return copy

    @property
    def regions(self) -> RegionSet | None:
        """Measured forward and backward regions and the gap (`detect_regions`, as the report shows them)."""
        curve = self.curve
        return self._cached("regions", lambda: detect_regions(curve) if curve is not None else None)

    @property
    def predicted_regions(self) -> RegionSet | None:
        """The nominal prediction's regions on the plan's frequencies (None without stored predictions)."""

        def compute() -> RegionSet | None:
            plan = self._nominal_table()
            plan = plan[plan["grid"] == "plan"].sort_values("freq_hz")
            if plan.empty:
                return None
            return detect_regions(curve_from_model(plan["freq_hz"].to_numpy(float),
                                                   plan["speed_mm_s"].to_numpy(float)))

        return self._cached("predicted_regions", compute)

    @property
    def peaks(self) -> pd.DataFrame:
        """Forward and backward peak (rows): freq_hz, freq_se_hz, speed_mm_s, speed_se_mm_s (standard errors, see
        `attrs["se_kind"]`), method, n_points, spacing_hz — the estimator of `sessions show` (analysis/peaks.py);
        NaN where the session moves significantly in no such direction."""

        def compute() -> pd.DataFrame:
            found = self.peak_set
            rows = {}
            for direction in ("forward", "backward"):
                peak = found.peaks.get(direction)
                rows[direction] = {name: getattr(peak, name) if peak is not None else None for name in _PEAK_COLUMNS}
            table = pd.DataFrame.from_dict(rows, orient="index", columns=list(_PEAK_COLUMNS))
            table.index.name = "direction"
            table = table.astype({c: float for c in _PEAK_COLUMNS if c not in ("method", "n_points")})
            table["n_points"] = table["n_points"].astype("Int64")
            table.attrs.update(se_kind=found.se_kind, repeats=found.repeats)
            return table

        table = self._cached("peaks", compute)
        copy = table.copy()
        copy.attrs = dict(table.attrs)
        return copy

    @property
    def peak_set(self) -> MeasuredPeaks:
        """The peak estimates as `labrig.session.summary.MeasuredPeaks` (the objects behind `peaks`)."""
        from labrig.session.summary import measured_peaks

        return self._cached("peak_set", lambda: measured_peaks(self._speed_table()))

    # ---- model and fits -------------------------------------------------------------------------------------
    @property
    def predictions(self) -> pd.DataFrame:
        """The stored model predictions: model ("nominal": the paper's 2-ms transient, `predictions.csv`; "steady":
        the steady state, when `labrig report --steady` stored it), grid ("plan" or "fine"), freq_hz, speed_mm_s,
        status (steady only: why a frequency has no steady speed)."""

        def compute() -> pd.DataFrame:
            parts = [self._nominal_table().assign(model="nominal")]
            steady = self._steady_table()
            if steady is not None:
                parts.append(steady.assign(model="steady"))
            table = pd.concat(parts, ignore_index=True)
            if "status" not in table.columns:
                table["status"] = None
            columns = ["model", "grid", "freq_hz", "speed_mm_s", "status"]
            return table[columns + [c for c in table.columns if c not in columns]]

        return self._cached("predictions", compute).copy()

    @property
    def fits(self) -> dict[str, FitData]:
        """Every readable stored fit (`labrig fit`), oldest first, by name; see `unreadable_fits` for the others."""
        return dict(self._cached("fits", self._load_fits)[0])

    @property
    def unreadable_fits(self) -> list[str]:
        """Names of fits that could not be read (damaged, or from an incompatible labrig)."""
        return list(self._cached("fits", self._load_fits)[1])

    # ---- per step -------------------------------------------------------------------------------------------
    def track(self, step_id: str) -> pd.DataFrame:
        """The per-frame trajectory of a step (frame, t_s, x/y in px and mm, found, quality, ...)."""
        self._record(step_id)
        track = self._tracks().get(step_id)
        if track is None:
            raise SessionError(f"step {step_id} of session {self.session_id} has no readable track "
                               f"({'not analysed' if step_id not in self._summaries() else 'its CSV is unreadable'})",
                               f"run labrig analyze {self.path} to track its video again")
        return track.copy()

    def frames(self, step_id: str, attempt: int | None = None) -> Iterator[tuple[int, float, Any]]:
        """The frames of a step's video as `(index, t_s, grey image)`, through labrig's video readers; the attempt
        in force unless `attempt` names another journaled one."""
        from labrig.analysis.video import open_video

        record = self._record(step_id, attempt)
        video = self._session.video_path(record)  # that step's file under videos/, no link followed
        if not video.exists():
            raise SessionError(f"the video of step {step_id} ({record.video}) is missing",
                               f"run labrig sessions check {self.path}")
        return _iterate(open_video(video))

    # ---- export ---------------------------------------------------------------------------------------------
    def to_xarray(self) -> xarray.Dataset:
        """The speeds as an `xarray.Dataset` over (run, freq_hz), with the summary over freq_hz (needs xarray)."""
        from labrig.data.many import speeds_dataset

        return speeds_dataset(self.speeds.assign(session=self.session_id, robot=self.robot_name),
                              self.summary.assign(session=self.session_id, robot=self.robot_name))

    # ---- internals ------------------------------------------------------------------------------------------
    def _cached(self, key: str, compute: Any) -> Any:
        value = self._cache.get(key, _MISSING)
        if value is _MISSING:
            value = self._cache[key] = compute()
        return value

    def _analysis_root(self, name: str | None) -> Path:
        if name is None:
            return self.path
        analyses = self.path / "analyses"
        if analyses.is_symlink():
            raise SessionError(f"{analyses} is a symbolic link", "labrig never follows links inside a session")
        root = paths.child(analyses, name, what="analysis name")
        if not (root / "tracks").is_dir() or (root / "tracks").is_symlink():
            known = ", ".join(self._list_analyses()) or "none"
            raise SessionError(f"session {self.session_id} has no re-analysis {name!r} (analyses: {known})",
                               "give one of those names, or make one with labrig analyze")
        return root

    def _list_analyses(self) -> list[str]:
        analyses = self.path / "analyses"
        if analyses.is_symlink() or not analyses.is_dir():
            return []
        return sorted(p.name for p in analyses.iterdir()
                      if paths.NAME.fullmatch(p.name) and p.is_dir() and not p.is_symlink())

    def _records(self) -> list[StepRecord]:
        return self._cached("records", self._session.steps)

    def _record(self, step_id: str, attempt: int | None = None) -> StepRecord:
        if attempt is None:
            found = next((r for r in self._records() if r.step_id == step_id), None)
        else:
            found = next((a.record for a in self._session.attempts()
                          if a.record.step_id == step_id and a.record.attempt == attempt), None)
        if found is None:
            what = f"step {step_id!r}" + (f" attempt {attempt}" if attempt is not None else "")
            raise SessionError(f"{what} is not in the journal of session {self.session_id}",
                               "see SessionData.steps for the recorded steps and attempts")
        return found

    def _summaries(self) -> dict[str, dict[str, Any]]:
        return self._cached("summaries", lambda: self._session.step_summaries(self._root))

    def _tracks(self) -> dict[str, pd.DataFrame | None]:
        def read_all() -> dict[str, pd.DataFrame | None]:
            return {r.step_id: _parse_track(self._session.read_track(self._root, r.step_id))
                    for r in self._records() if r.step_id in self._summaries()}

        return self._cached("tracks", read_all)

    def _has_track(self) -> dict[str, bool]:
        return {step_id: track is not None for step_id, track in self._tracks().items()}

    def _speed_table(self) -> pd.DataFrame:
        return self._cached("speed_table", lambda: self._session.speeds(self._analysis))

    def _aggregate(self) -> SpeedCurve | None:
        table = self._speed_table()
        if not pd.to_numeric(table["speed_mm_s"], errors="coerce").notna().any():
            return None
        return aggregate_repeats(table)

    def _nominal_table(self) -> pd.DataFrame:
        return self._cached("nominal", self._session.predictions)

    def _steady_table(self) -> pd.DataFrame | None:
        from labrig.predictions import read_steady_predictions

        return self._cached("steady", lambda: read_steady_predictions(self.path))

    def _load_fits(self) -> tuple[dict[str, FitData], list[str]]:
        from labrig.report.session_fit import load_fits

        skipped: list[str] = []
        found = {stored.name: fit_data(stored, table) for stored, table in load_fits(self._session, skipped)}
        return found, skipped


def _iterate(source: Any) -> Iterator[tuple[int, float, Any]]:
    with source:
        yield from source


def _parse_track(data: bytes | None) -> pd.DataFrame | None:
    """A trajectory CSV (bytes read without following links) as a DataFrame, or None when unusable."""
    if data is None:
        return None
    try:
        track = pd.read_csv(io.BytesIO(data))
    except (OSError, ValueError):
        return None
    if not {"x_mm", "y_mm", "found"} <= set(track.columns):
        return None
    track["found"] = track["found"].astype(str).str.lower().isin(["true", "1", "1.0"])
    return track


def open_session(session: str | Path = "latest", sessions_dir: str | Path = DEFAULT_SESSIONS_DIR,
                 analysis: str | None = None) -> SessionData:
    """Open a session read-only: a folder, a session id under `sessions_dir`, or "latest".

    A missing or hostile session raises `labrig.errors.SessionError` with the one-line message the CLI prints.
    """
    if isinstance(session, SessionData):
        return session
    return SessionData(open_store(session, Path(sessions_dir)), analysis=analysis)
