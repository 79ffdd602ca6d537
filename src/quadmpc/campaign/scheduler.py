"""Reaching a campaign's Dask scheduler, and saying in words why it cannot be reached.

The address picks the scheduler and its protocol (``tcp://``, ``tls://``, ...); the
certificates come from Dask's configuration (``distributed.comm.tls.*``, read by
:class:`distributed.Security`), never from the address. :func:`open_client` checks the
address against that configuration, makes one connection to the scheduler (the handshake
the client would make) and only then starts the :class:`distributed.Client`, so a refused
connection leaves no half-started client behind. Every failure becomes a
:class:`SchedulerError` whose message names the address and the reason; docs/design/campaigns.md
"Secured schedulers and connection failures" lists which exception distributed
raises for each failure and the words it maps to.
"""
from __future__ import annotations

import contextlib
import logging
import re
import socket
import ssl

__all__ = ["SchedulerError", "open_client", "scheduler_security", "failure_reason", "unreachable", "lost",
           "lost_connection_unlogged"]


class SchedulerError(ValueError):
    """The campaign's Dask scheduler cannot be reached, refuses the connection or goes away.

    The message is one line naming the address and the reason. A ValueError, so that the
    command line reports it as it reports bad input (one line, exit status 2)."""


def unreachable(address, reason):
    """The :class:`SchedulerError` of a scheduler that cannot be reached."""
    return SchedulerError(f"cannot reach the Dask scheduler at '{address}': {reason}")


def lost(address, reason, stored):
    """The :class:`SchedulerError` of a scheduler that went away mid-campaign, ``stored``
    flights of the campaign being in the store."""
    return SchedulerError(f"lost the Dask scheduler at '{address}' mid-campaign: {reason}; "
                          f"{stored} flights are stored, run the same command again to fly the rest")


def _tls_settings():
    """(configuration key, value) of the client's TLS files in Dask's configuration."""
    import dask
    return [(key, dask.config.get(key, None)) for key in
            ("distributed.comm.tls.ca-file", "distributed.comm.tls.client.cert", "distributed.comm.tls.client.key")]


def scheduler_security(address):
    """The :class:`distributed.Security` of Dask's configuration, checked against ``address``.

    Returns
    -------
    distributed.Security

    Raises
    ------
    SchedulerError
        An unknown scheme; an unencrypted scheme while ``distributed.comm.require-encryption``
        is set; an encrypted scheme without the client's certificates in the configuration,
        or with files that cannot be read.
    """
    from distributed import Security
    from distributed.comm.addressing import parse_address
    from distributed.comm.registry import backends, get_backend

    try:
        scheme, _ = parse_address(address)
        backend = get_backend(scheme)
    except (ValueError, TypeError):
        scheme = str(address).partition("://")[0]
        raise unreachable(address, f"unknown address scheme '{scheme}://' (Dask knows "
                                   + ", ".join(f"{s}://" for s in sorted(backends)) + ")") from None
    security = Security()
    encrypted = getattr(backend.get_connector(), "encrypted", False)
    if security.require_encryption and not encrypted:
        raise unreachable(address, f"Dask's configuration requires encryption "
                                   f"(distributed.comm.require-encryption) and {scheme}:// is not encrypted; "
                                   f"give the scheduler's tls:// address")
    if not encrypted:
        return security
    try:
        context = security.get_connection_args("client")["ssl_context"]
    except (OSError, ssl.SSLError) as e:
        for key, path in _tls_settings():
            if path and "\n" not in str(path):
                try:
                    with open(path, "rb"):
                        pass
                except OSError as missing:
                    raise unreachable(address, f"{key} '{path}' cannot be read "
                                               f"({missing.strerror or type(missing).__name__})") from None
        raise unreachable(address, f"the TLS files of Dask's configuration cannot be loaded "
                                   f"({_ssl_words(e)})") from None
    if context is None:
        raise unreachable(address, f"{scheme}:// needs certificates in Dask's configuration: "
                                   f"distributed.comm.tls.ca-file, distributed.comm.tls.client.cert and "
                                   f"distributed.comm.tls.client.key (or DASK_DISTRIBUTED__COMM__TLS__CA_FILE, "
                                   f"..._CLIENT__CERT, ..._CLIENT__KEY)")
    return security


def open_client(address, timeout):
    """A :class:`distributed.Client` connected to the scheduler at ``address``.

    Parameters
    ----------
    address : str
    timeout : float, s, to connect (distributed retries a refused connection until then)

    Raises
    ------
    SchedulerError
    """
    import asyncio
    from concurrent.futures import ThreadPoolExecutor

    from distributed import Client
    from distributed.comm import connect

    security = scheduler_security(address)

    async def probe():
        comm = await connect(address, timeout=timeout, **security.get_connection_args("client"))
        await comm.close()

    # in a thread of its own: the caller may be inside an event loop (a notebook)
    with ThreadPoolExecutor(1) as pool:
        try:
            pool.submit(asyncio.run, probe()).result()
        except Exception as e:  # noqa: BLE001 - every way of failing becomes its reason in words
            raise unreachable(address, failure_reason(e, address, timeout)) from None
    try:
        return Client(address, security=security, timeout=timeout, set_as_default=False)
    except Exception as e:  # noqa: BLE001 - the scheduler went away or refused after the probe
        raise unreachable(address, failure_reason(e, address, timeout)) from None


def _chain(e):
    """``e`` and its causes, outermost first."""
    seen = []
    while e is not None and len(seen) < 16 and all(e is not s for s in seen):
        seen.append(e)
        e = e.__cause__ or e.__context__
    return seen


def _ssl_words(e):
    """An ssl error in words: "certificate verify failed: self-signed certificate"."""
    text = getattr(e, "verify_message", None) or getattr(e, "reason", None)
    if isinstance(e, ssl.SSLCertVerificationError) and text:
        return f"certificate verify failed: {text}"
    if text:
        return str(text).replace("_", " ").lower()
    return _words(e)


def _words(e):
    """The first line of an exception's text without the reprs of distributed's objects."""
    text = re.sub(r"in <[^>]*>:\s*", "", str(e).splitlines()[0] if str(e) else "")
    text = re.sub(r"<[^>]*>", "", text).strip()
    return f"{type(e).__name__}: {text}" if text else type(e).__name__


def failure_reason(e, address, timeout):
    """Why a connection to the scheduler at ``address`` failed, in words (no object reprs).

    Parameters
    ----------
    e : Exception, from ``distributed.comm.connect`` or ``distributed.Client``
    address : str
    timeout : float, s
    """
    from distributed.comm.core import CommClosedError

    chain = _chain(e)
    encrypted = str(address).partition("://")[0] in ("tls", "wss")
    not_tls = "TLS handshake failed: the scheduler does not speak TLS (is it a tcp:// scheduler?)"
    for x in chain:
        if isinstance(x, ssl.SSLCertVerificationError):
            return (f"TLS refused: the scheduler's certificate is not signed by the CA of "
                    f"distributed.comm.tls.ca-file ({_ssl_words(x)})")
        if isinstance(x, ssl.SSLError) and not isinstance(x, ssl.SSLEOFError):
            words = _ssl_words(x)
            if "wrong version number" in words:
                return not_tls
            if "alert" in words:
                return (f"TLS refused by the scheduler: it does not accept this client's certificate "
                        f"(distributed.comm.tls.client.cert; {words})")
            return f"TLS handshake failed ({words})"
    if encrypted and isinstance(e, ValueError) and "ssl" in str(e).lower():
        return not_tls       # "IOStream is not idle; cannot convert to SSL": the plain scheduler spoke first
    if isinstance(e, CommClosedError):
        if encrypted:   # TLS 1.3: a refused client certificate may reach the client as a closed stream
            return ("TLS refused by the scheduler: it closed the connection in the handshake (does it accept "
                    "this client's certificate, distributed.comm.tls.client.cert?)")
        return ("the scheduler closed the connection during the handshake; a TLS-only scheduler does this "
                "to an address that is not tls://")
    if isinstance(e, OSError):
        # distributed retries until the timeout; the cause is the last attempt's (refused, unknown
        # host, or the attempt the deadline cut short), so the reason starts the same for all
        root = chain[-1]
        if isinstance(root, ConnectionRefusedError):
            return f"no answer within {timeout:g} s: connection refused (nothing listens on that port)"
        if isinstance(root, socket.gaierror):
            host = str(address).partition("://")[2].rsplit(":", 1)[0] or str(address)
            return f"no answer within {timeout:g} s: unknown host '{host}' ({root.strerror or root})"
        if isinstance(root, TimeoutError) or "timed out" in str(e).lower():
            return f"no answer within {timeout:g} s (is a scheduler running at that address?)"
    if isinstance(e, ImportError):
        return f"the scheduler refused this client ({_words(e)})"
    if type(e) is ValueError and str(e):   # distributed's own words on the address
        return _words(e).split(": ", 1)[1]
    return _words(e)


class _LostConnectionNotes(logging.Filter):
    """Drops the client's own notes of a lost scheduler: the closed stream ("Batched Comm
    Closed", with a traceback), "Client report stream closed", "Reconnecting...", "Failed to
    reconnect" and the traceback of a task cancelled by closing the client (its reconnection)."""

    PREFIXES = ("Batched Comm Closed", "Client report stream closed", "Reconnecting", "Failed to reconnect")

    def filter(self, record):
        if record.getMessage().startswith(self.PREFIXES):
            return False
        import asyncio
        return not (record.exc_info and isinstance(record.exc_info[1], asyncio.CancelledError))


@contextlib.contextmanager
def lost_connection_unlogged(names=("distributed.batched", "distributed.client")):
    """Inside the block, distributed's client does not log that it lost its scheduler (the
    campaign says it in one line); every other record passes."""
    notes = _LostConnectionNotes()
    loggers = [logging.getLogger(n) for n in names]
    for lg in loggers:
        lg.addFilter(notes)
    try:
        yield
    finally:
        for lg in loggers:
            lg.removeFilter(notes)
