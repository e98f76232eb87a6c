"""A number of LANES draws at once, for numba: `Lanes`, held in one LLVM vector of
doubles (a CPU's SIMD register), with + - * / lane by lane and math.sin and math.cos
lane by lane on libm's (as `sincos`). A plain float function of + - * /, sin and cos
compiled by numba on Lanes (device_sim.kernel: eq. (2) and its RK4) then runs LANES
draws' independent arithmetic side by side, each lane through the same IEEE operations
in the same order as the function on one Python float: IEEE arithmetic rounds each
lane of a vector operation as it rounds a single one, and no fast-math or fused
multiply-add is asked for. Imported only for a batch (it imports numba)."""

from __future__ import annotations

import math
import operator
from typing import Any

import numpy as np
from llvmlite import ir
from numba.core import types
from numba.extending import intrinsic, models, overload, register_model

from heli_hil.jit import numba

LANES = 4  # an AVX2 register of doubles; 8 measured no faster (docs/benchmarks.md)
_VECTOR = ir.VectorType(ir.DoubleType(), LANES)
_I32 = ir.IntType(32)


class LanesType(types.Type):
    """numba's type of LANES float64 numbers held as one."""

    def __init__(self) -> None:
        super().__init__(name=f"Lanes{LANES}")


lanes_type = LanesType()


@register_model(LanesType)
class _LanesModel(models.PrimitiveModel):
    def __init__(self, dmm: Any, fe_type: Any):
        super().__init__(dmm, fe_type, _VECTOR)


def _vector(context: Any, builder: Any, value: Any, kind: Any) -> Any:
    """`value` of numba type `kind` as Lanes: itself, or a number in every lane."""
    if isinstance(kind, LanesType):
        return value
    x = context.cast(builder, value, kind, types.float64)
    v = ir.Constant(_VECTOR, ir.Undefined)
    for i in range(LANES):
        v = builder.insert_element(v, x, ir.Constant(_I32, i))
    return v


@intrinsic
def splat(typingctx: Any, x: Any) -> Any:
    """A number in every lane."""
    if isinstance(x, (types.Float, types.Integer)):

        def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
            return _vector(context, builder, args[0], sig.args[0])

        return lanes_type(x), codegen
    return None


@intrinsic
def lane(typingctx: Any, x: Any, i: Any) -> Any:
    """Lane `i` of `x`, a float."""
    if isinstance(x, LanesType) and isinstance(i, types.Integer):

        def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
            return builder.extract_element(args[0], builder.trunc(args[1], _I32))

        return types.float64(x, i), codegen
    return None


@intrinsic
def with_lane(typingctx: Any, x: Any, i: Any, value: Any) -> Any:
    """`x` with lane `i` set to the float `value`."""
    if isinstance(x, LanesType) and isinstance(i, types.Integer):

        def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
            v = context.cast(builder, args[2], sig.args[2], types.float64)
            return builder.insert_element(args[0], v, builder.trunc(args[1], _I32))

        return lanes_type(x, i, value), codegen
    return None


def _arithmetic(op: Any, emit: str) -> None:
    """`op` (+ - * /) on Lanes, or on Lanes and a number: one vector instruction."""

    @intrinsic
    def vector_op(typingctx: Any, a: Any, b: Any) -> Any:
        def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
            x = _vector(context, builder, args[0], sig.args[0])
            return getattr(builder, emit)(x, _vector(context, builder, args[1], sig.args[1]))

        return lanes_type(a, b), codegen

    @overload(op)
    def lanes_op(a, b):  # type: ignore[no-untyped-def]  # numba: the same names as the impl's
        kinds = (LanesType, types.Float, types.Integer)
        if LanesType in (type(a), type(b)) and isinstance(a, kinds) and isinstance(b, kinds):
            return lambda a, b: vector_op(a, b)
        return None


for _op, _emit in ((operator.add, "fadd"), (operator.sub, "fsub"),
                   (operator.mul, "fmul"), (operator.truediv, "fdiv")):  # fmt: skip
    _arithmetic(_op, _emit)


def _libm(fn: Any) -> None:
    """math.sin or math.cos on Lanes: libm's, lane by lane."""

    @overload(fn)
    def lanes_fn(x):  # type: ignore[no-untyped-def]  # numba: the same names as the impl's
        if isinstance(x, LanesType):

            def each(x):  # type: ignore[no-untyped-def]
                y = x
                for i in range(LANES):
                    y = with_lane(y, i, fn(lane(x, i)))
                return y

            return each
        return None


_libm(math.sin)
_libm(math.cos)


@numba.njit(cache=True)
def load(a: np.ndarray, j: int) -> Any:
    """Draws j to j + LANES - 1 of `a` as Lanes (past its end: its last draw again)."""
    last = a.shape[0] - 1
    x = splat(0.0)
    for i in range(LANES):
        x = with_lane(x, i, a[min(j + i, last)])
    return x


@numba.njit(cache=True)
def store(out: np.ndarray, j: int, x: Any) -> None:
    """Lanes `x` into draws j to j + LANES - 1 of `out` (those it has)."""
    for i in range(min(LANES, out.shape[0] - j)):
        out[j + i] = lane(x, i)
