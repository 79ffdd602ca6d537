"""Export a controller as a self-contained C library (docs/design/c-export.md "C export").

:func:`export_c` writes the C99 sources (``generator``); ``build`` compiles them
with the host's C compiler into a shared library and flies it behind the
:class:`~quadmpc.interfaces.Controller` interface (:class:`~.build.CController`).
"""
from .generator import DAQP_VERSION, EXPORTABLE, ExportError, export_c

__all__ = ["export_c", "ExportError", "EXPORTABLE", "DAQP_VERSION"]
