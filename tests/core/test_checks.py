import pytest
import torch

from srtorch.core import (
    BurstError,
    Registry,
    ShapeError,
    SrtorchError,
    check_choice,
    check_finite,
    check_shape,
)
from srtorch.core.dtypes import float_dtype, linalg_dtype


class TestCheckShape:
    def test_smoke(self):
        assert check_shape(torch.zeros(2, 3, 1, 4, 5), "B N C H W") == {
            "B": 2,
            "N": 3,
            "C": 1,
            "H": 4,
            "W": 5,
        }

    def test_fixed_and_pinned(self):
        assert check_shape(torch.zeros(2, 1, 4, 5), "B 1 H W")["H"] == 4
        with pytest.raises(ShapeError, match=r"image must have shape \(B, 1, H, W\), got \(2, 3, 4, 5\)"):
            check_shape(torch.zeros(2, 3, 4, 5), "B 1 H W", name="image")
        with pytest.raises(ShapeError, match="must have C = 3"):
            check_shape(torch.zeros(2, 1, 4, 5), "B C H W", C=3)

    def test_repeated_letter(self):
        check_shape(torch.zeros(4, 3, 3), "N K K")
        with pytest.raises(ShapeError, match="equal sizes for K"):
            check_shape(torch.zeros(4, 3, 2), "N K K")

    def test_exception_types(self):
        with pytest.raises(TypeError, match="must be a torch.Tensor, got list"):
            check_shape([1, 2], "N")
        assert issubclass(ShapeError, ValueError) and issubclass(ShapeError, SrtorchError)
        assert issubclass(BurstError, ValueError)


def test_check_finite():
    check_finite(torch.ones(3))
    check_finite(torch.tensor([1, 2]))  # integers are always finite
    with pytest.raises(ValueError, match="0 NaN and 2 infinite"):
        check_finite(torch.tensor([float("inf"), -float("inf"), 0.0]))


def test_check_choice_lists_options():
    with pytest.raises(ValueError, match="unknown solver 'x'; choose one of: a, b"):
        check_choice("x", ["b", "a"], "solver")


def test_registry():
    reg = Registry("thing")
    reg.add("a", 1)
    assert reg["a"] == 1 and len(reg) == 1 and "a" in reg and "b" not in reg
    with pytest.raises(ValueError, match="registered twice"):
        reg.add("a", 2)
    with pytest.raises(ValueError, match="unknown thing 'b'; choose one of: a"):
        reg["b"]


def test_dtypes():
    assert linalg_dtype(torch.zeros(1, dtype=torch.bfloat16)) == torch.float32
    assert linalg_dtype(torch.zeros(1, dtype=torch.float64)) == torch.float64
    assert float_dtype(torch.zeros(1, dtype=torch.int64)) == torch.float32
