"""Optional parts of quadmpc and the error that names the extra to install.

quadmpc's core flies, tests and reports the paper's controller. Parts that need more are
extras (``pip install 'quadmpc[NAME]'``, pyproject ``[project.optional-dependencies]``):

* ``campaign``: Dask (``dask[distributed]``) for ``quadmpc campaign`` and
  :func:`quadmpc.campaign.run_campaign`;
* ``rotorpy``: RotorPy 3.0.0, to fly quadmpc in RotorPy and RotorPy on quadmpc's references;
* ``crazyflie``: cflib, to stream a reference to a Crazyflie (:mod:`quadmpc.integrations.crazyflie`).

This module imports nothing heavy: the CLI catches :class:`MissingExtraError` on every command.
"""
from __future__ import annotations

__all__ = ["MissingExtraError"]


class MissingExtraError(ImportError):
    """An optional dependency is not installed; the message is one line naming the extra.

    Parameters
    ----------
    what : str
        What needs it (``"campaigns"``).
    package : str
        The missing distribution (``"dask[distributed]"``).
    extra : str
        The quadmpc extra that installs it (``"campaign"``).
    """

    def __init__(self, what, package, extra):
        super().__init__(f"{what} need {package}, an optional dependency: pip install 'quadmpc[{extra}]'")
        self.extra = extra
