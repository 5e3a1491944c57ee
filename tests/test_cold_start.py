"""Cold start (issue 35): the terminal says when the model's kernels compile, and only then; the background
predictions of run-sweep hand back their result or their error."""

from __future__ import annotations

import numba
import pytest

from labrig.analysis._jit import on_first_compile
from labrig.cli.main import run
from labrig.cli.model_options import COMPILE_NOTICE


def test_the_first_compile_in_the_block_is_announced_once_and_a_compiled_kernel_is_not() -> None:
    @numba.njit(cache=False)
    def twice(x):  # a new function: numba compiles it at its first call
        return 2 * x

    @numba.njit(cache=False)
    def thrice(x):
        return 3 * x

    seen: list[str] = []
    with on_first_compile(seen.append):
        assert twice(2) == 4 and thrice(2) == 6  # two compiles, one notice
    assert seen == ["test_the_first_compile_in_the_block_is_announced_once_and_a_compiled_kernel_is_not.<locals>"
                    ".twice"]
    again: list[str] = []
    with on_first_compile(again.append):
        assert twice(3) == 6  # already compiled for int64: nothing to say
    assert again == []
    after: list[str] = []
    with on_first_compile(after.append):
        pass
    assert twice(2.5) == 5.0 and after == []  # outside the block, a compile is not reported to it


def test_a_warm_predict_does_not_claim_to_compile(capsys) -> None:
    """The suite warms numba's cache first (conftest), so predict loads its kernels and stays silent about it."""
    assert run(["predict", "--robot", "60deg", "--start", "35k", "--stop", "35k"]) == 0
    out = capsys.readouterr().out
    assert "35 kHz" in out and COMPILE_NOTICE not in out


def test_background_work_returns_its_result_or_raises_its_error() -> None:
    from labrig.cli.sweep_cmds import _in_background

    assert _in_background(lambda a, b: a + b, 2, 3)() == 5

    def fails() -> None:
        raise ValueError("no model today")

    with pytest.raises(ValueError, match="no model today"):
        _in_background(fails)()
