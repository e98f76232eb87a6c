"""Controllers for tests/test_batched.py: the iPD's equations flown one draw at a time
(not batchable), the same written as a user's numpy controller, and a controller that
claims to be batchable but branches on its input, so it fails on arrays (the campaign
then flies its draws one by one)."""

from heli_hil.controllers.base import ControllerContext, Pair
from heli_hil.controllers.ipd import IPD, IpdParams
from heli_hil.references import RefSample


class PlainIPD(IPD):
    name = "plain_ipd"
    batchable = False

    @classmethod
    def from_config(cls, ctx: ControllerContext) -> IPD:
        return cls(ctx.params(IpdParams, "ipd"), ctx.derivative_filter, ctx.period_s)


class NumpyIPD(PlainIPD):
    """The iPD's step as a user's batchable controller is written: elementwise on the
    arrays (TrackingError on arrays, then numpy), not through the compiled kernel."""

    name = "numpy_ipd"
    batchable = True

    def step(self, t: float, y: Pair, ref: RefSample, u_prev: Pair) -> Pair:
        return self.mfc(y, ref, u_prev)


class ClaimsBatchable(PlainIPD):
    name = "claims_batchable"
    batchable = True

    def step(self, t: float, y: Pair, ref: RefSample, u_prev: Pair) -> Pair:
        u = self.mfc(y, ref, u_prev)
        return u if y[0] == y[0] else (0.0, 0.0)  # an `if` on an array raises


class ConstantVolts(PlainIPD):
    """12 V on pitch, 3 V on yaw, from the first cycle: an open-loop push off the stop."""

    name = "constant_volts"
    batchable = True

    def step(self, t: float, y: Pair, ref: RefSample, u_prev: Pair) -> Pair:
        return (12.0, 3.0)


class BiasedIPD(IPD):
    """A user's iPD with a law of its own: the shipped u_mfc (eq. 10) plus 0.5 V on
    pitch and 0.9 of it on yaw, through `mfc` (elementwise, so it may fly batches)."""

    name = "biased_ipd"

    @classmethod
    def from_config(cls, ctx: ControllerContext) -> IPD:
        return cls(ctx.params(IpdParams, "ipd"), ctx.derivative_filter, ctx.period_s)

    def mfc(self, y: Pair, ref: RefSample, u_prev: Pair) -> Pair:
        u = super().mfc(y, ref, u_prev)
        return (u[0] + 0.5, 0.9 * u[1])
