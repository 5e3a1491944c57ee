"""`labrig.open_sessions`: many sessions (a lab's archive, several robots or days) as one tidy table."""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import pandas as pd

from labrig.data.session import SessionData, open_session
from labrig.errors import LabrigError, SessionError
from labrig.session.find import DEFAULT_SESSIONS_DIR, session_folders

if TYPE_CHECKING:
    import xarray

#: The leading columns of `SessionSet.frame`.
KEY_COLUMNS = ["robot", "session", "run", "freq_hz"]


@dataclass(frozen=True)
class Skipped:
    """A session `open_sessions(..., on_error="skip")` left out, and why (the CLI's one-line message)."""

    folder: Path
    problem: str


class SessionSet:
    """Several sessions read-only: `frame` (every analysed step of every session, tidy), `summary` (per session and
    frequency), the `SessionData` of each, and `to_xarray()`."""

    def __init__(self, sessions: list[SessionData], skipped: list[Skipped]) -> None:
        self._sessions = tuple(sessions)
        self.skipped = tuple(skipped)
        self._frame: pd.DataFrame | None = None
        self._summary: pd.DataFrame | None = None

    def __len__(self) -> int:
        return len(self._sessions)

    def __iter__(self) -> Iterator[SessionData]:
        return iter(self._sessions)

    def __getitem__(self, key: int | str) -> SessionData:
        if isinstance(key, int):
            return self._sessions[key]
        for data in self._sessions:
            if data.session_id == key:
                return data
        raise KeyError(key)

    def __repr__(self) -> str:
        return f"<SessionSet of {len(self)} sessions" + (f", {len(self.skipped)} skipped>" if self.skipped else ">")

    @property
    def frame(self) -> pd.DataFrame:
        """robot, session, run, freq_hz, speed_mm_s, speed_se_mm_s, quality, flags, ... one row per analysed step."""
        if self._frame is None:
            parts = [_keyed(d.speeds, d) for d in self._sessions]
            self._frame = _concat(parts, KEY_COLUMNS)
        return self._frame.copy()

    @property
    def summary(self) -> pd.DataFrame:
        """robot, session, freq_hz, n, mean_mm_s, std_mm_s, sem_mm_s, ... one row per session and frequency."""
        if self._summary is None:
            parts = [_keyed(d.summary, d) for d in self._sessions]
            self._summary = _concat(parts, ["robot", "session", "freq_hz"])
        return self._summary.copy()

    def to_xarray(self) -> xarray.Dataset:
        """The speeds over (session, run, freq_hz) and the summary over (session, freq_hz); `robot` per session."""
        return speeds_dataset(self.frame, self.summary)


def open_sessions(sessions: str | Path | Iterable[str | Path | SessionData] = DEFAULT_SESSIONS_DIR,
                  sessions_dir: str | Path = DEFAULT_SESSIONS_DIR,
                  on_error: Literal["raise", "skip"] = "raise") -> SessionSet:
    """Every session under a folder (oldest first), or the sessions listed (folders, ids under `sessions_dir`,
    "latest", or `SessionData`). `on_error="skip"` leaves an unreadable session out and records why in `skipped`."""
    if on_error not in ("raise", "skip"):
        raise LabrigError(f"on_error={on_error!r} is not known", "use 'raise' or 'skip'")
    if isinstance(sessions, (str, Path)):
        folder = Path(sessions).expanduser()
        if not folder.is_dir():
            raise SessionError(f"the sessions folder {folder} does not exist" if not folder.exists() else
                               f"{folder} is not a folder", "give the folder holding the session folders, or a list")
        if (folder / "session.json").exists():  # one session's own folder
            refs: list[str | Path | SessionData] = [folder]
        else:
            refs = list(session_folders(folder))
            if not refs:
                raise SessionError(f"no sessions under {folder}", "give the folder holding the session folders")
    else:
        refs = list(sessions)
    opened: list[SessionData] = []
    skipped: list[Skipped] = []
    for ref in refs:
        try:
            opened.append(open_session(ref, sessions_dir) if not isinstance(ref, SessionData) else ref)
        except SessionError as exc:
            if on_error == "raise":
                raise
            skipped.append(Skipped(Path(str(ref)), str(exc)))
    ids = [d.session_id for d in opened]
    if len(set(ids)) != len(ids):
        raise SessionError("the same session is given twice", "name each session once")
    return SessionSet(opened, skipped)


def speeds_dataset(frame: pd.DataFrame, summary: pd.DataFrame) -> xarray.Dataset:
    """Tidy speed and summary tables as one `xarray.Dataset` (speeds over session × run × freq_hz)."""
    try:
        import xarray as xr
    except ImportError:
        raise LabrigError("to_xarray needs xarray, which is not installed",
                          "install it with: pip install 'labrig[xarray]'") from None
    per_step = frame.set_index(["session", "run", "freq_hz"])[["speed_mm_s", "speed_se_mm_s"]]
    per_freq = summary.set_index(["session", "freq_hz"]).drop(columns=["robot"], errors="ignore")
    per_freq = per_freq.add_prefix("summary_")
    robots = frame.drop_duplicates("session").set_index("session")["robot"]
    if robots.empty:
        robots = summary.drop_duplicates("session").set_index("session")["robot"]
    data = xr.merge([xr.Dataset.from_dataframe(per_step), xr.Dataset.from_dataframe(per_freq)])
    data = data.assign_coords(robot=("session", robots.reindex(data["session"].values).to_numpy()))
    data["speed_mm_s"].attrs.update(units="mm/s", description="measured speed of each step")
    data["speed_se_mm_s"].attrs.update(units="mm/s", description="tracking-only standard error of each step")
    data["freq_hz"].attrs.update(units="Hz")
    return data


def _keyed(table: pd.DataFrame, data: SessionData) -> pd.DataFrame:
    return table.assign(robot=data.robot_name, session=data.session_id)


def _concat(parts: list[pd.DataFrame], keys: list[str]) -> pd.DataFrame:
    parts = [p for p in parts if len(p)]
    if not parts:
        return pd.DataFrame(columns=keys)
    table = pd.concat(parts, ignore_index=True)
    return table[keys + [c for c in table.columns if c not in keys]]
