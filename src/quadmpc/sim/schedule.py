"""When a loop calls a controller's slow part: the one rule every loop (Python, compiled,
gymnasium's expert) applies to a controller's rates."""
from __future__ import annotations

__all__ = ["plan_every"]


def plan_every(controller, cfg):
    """Attitude steps between two ``plan`` calls (0: the controller has no slow part);
    checks the controller's rates against the loop's."""
    dt = getattr(controller, "dt", cfg.dt_attitude)
    if abs(dt - cfg.dt_attitude) > 1e-12 * cfg.dt_attitude:
        raise ValueError(f"controller {getattr(controller, 'name', '')!r} was built for an attitude step of "
                         f"{dt:g} s, the loop steps {cfg.dt_attitude:g} s (pass dt_attitude to make_controller)")
    period = getattr(controller, "plan_period", None)
    if period is None:
        return 0
    ratio = period / cfg.dt_attitude
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise ValueError(f"controller {getattr(controller, 'name', '')!r}: its plan period {period:g} s is not a "
                         f"whole multiple of the attitude step {cfg.dt_attitude:g} s")
    return int(round(ratio))
