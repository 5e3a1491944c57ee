"""The generated DOP853 step is what its generator writes, and numba's cache follows every model source."""

from __future__ import annotations

from pathlib import Path

from labrig.analysis import _jit
from labrig.analysis.model import dop853_codegen


def test_committed_step_is_the_generators_output() -> None:
    assert dop853_codegen.TARGET.read_text() == dop853_codegen.render(), (
        "analysis/model/_dop853_step.py is stale: run python analysis/model/dop853_codegen.py")


def test_stale_kernels_are_dropped_when_any_source_changes(tmp_path: Path) -> None:
    kernel, data = tmp_path / "fast.run_speed-1.py311.nbi", tmp_path / "fast.run_speed-1.py311.1.nbc"
    kernel.write_text("index")
    data.write_text("code")
    package = Path(dop853_codegen.__file__).parent
    assert _jit.drop_stale_cache(tmp_path, package)  # no stamp yet: compiled from unknown sources
    assert not kernel.exists() and not data.exists()
    kernel.write_text("index")
    assert not _jit.drop_stale_cache(tmp_path, package)  # stamped with today's sources: kept
    assert kernel.exists()
    (tmp_path / _jit._STAMP).write_text("0" * 64)  # as if compiled before an edit of any model file
    assert _jit.drop_stale_cache(tmp_path, package) and not kernel.exists()
    assert (tmp_path / _jit._STAMP).read_text() == _jit.sources_digest(package)
