"""`labrig export`: a session's tables (`SessionData`) as Parquet or CSV files for a lab's data store."""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Literal

import pandas as pd

from labrig.atomic import write_bytes_atomic, write_text_atomic
from labrig.data.session import SessionData
from labrig.errors import ConfigError, SessionError

ExportFormat = Literal["parquet", "csv"]
#: The tables written, in this order; each file is `<name>.<format>`.
TABLES = ("steps", "speeds", "summary", "peaks", "predictions", "fit_params")


def have_pyarrow() -> bool:
    """Whether pandas can write Parquet here (through pyarrow)."""
    import importlib.util

    return importlib.util.find_spec("pyarrow") is not None


def export_tables(data: SessionData) -> dict[str, pd.DataFrame]:
    """The tables of a session, as `labrig export` writes them (`fit_params`: one row per fit and parameter)."""
    fits = [fit.params.reset_index().assign(fit=name, chi2=fit.chi2, dof=fit.dof, curve=fit.curve,
                                             freq_lo_hz=fit.freq_lo_hz, freq_hi_hz=fit.freq_hi_hz,
                                             uncertainty=fit.uncertainty)
            for name, fit in data.fits.items()]
    fit_params = (pd.concat(fits, ignore_index=True) if fits else
                  pd.DataFrame(columns=["param", "value", "err", "nominal", "unit", "determined", "fit"]))
    tables = {"steps": data.steps, "speeds": data.speeds, "summary": data.summary,
              "peaks": data.peaks.reset_index(), "predictions": data.predictions, "fit_params": fit_params}
    for table in tables.values():
        table.insert(0, "session", data.session_id)
    return tables


def export_session(data: SessionData, out: Path, fmt: ExportFormat = "parquet") -> list[Path]:
    """Write the session's tables and its manifest (`manifest.json`) into the folder `out`; return the files."""
    if fmt not in ("parquet", "csv"):
        raise ConfigError(f"--format {fmt!r} is not known", "use parquet or csv")
    if fmt == "parquet" and not have_pyarrow():
        raise ConfigError("--format parquet needs pyarrow, which is not installed",
                          "install it with: pip install 'labrig[parquet]', or use --format csv")
    out = Path(out)
    if out.resolve().is_relative_to(data.path.resolve()):
        raise ConfigError(f"--out {out} is inside the session", "export somewhere else: a session is never written "
                                                                "by export")
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out} is a file", "give a folder (it is created if missing)")
    written = []
    try:
        out.mkdir(parents=True, exist_ok=True)
        for name, table in export_tables(data).items():
            path = out / f"{name}.{fmt}"
            if fmt == "parquet":
                buffer = io.BytesIO()
                table.to_parquet(buffer, index=False)
                write_bytes_atomic(path, buffer.getvalue())
            else:
                write_text_atomic(path, table.to_csv(index=False))
            written.append(path)
        manifest = out / "manifest.json"
        write_text_atomic(manifest, json.dumps(json.loads(data.manifest.model_dump_json()), indent=2))
        written.append(manifest)
    except OSError as exc:
        raise SessionError(f"cannot write the export to {out} ({exc.strerror})", "pass a writable --out") from None
    return written
