"""Which hosts a local server answers: the one loopback rule of the inspection page, the authoring app and
the command line that starts them. Standard library only.

A server bound to a loopback address answers only requests whose ``Host`` header names a loopback host
(so that a web page elsewhere cannot reach it by pointing its own DNS name at 127.0.0.1: DNS rebinding),
and only requests from its own pages: a request whose ``Origin`` header names another site or another
local server is refused. A server bound to a public address accepts any ``Host`` (``"*"``), but still only
requests from its own pages.

>>> allowed_hosts_for("127.0.0.1")
('127.0.0.1', 'localhost', '::1', '[::1]')
>>> host_name("[::1]:8000"), host_name("LocalHost:80")
('[::1]', 'localhost')
>>> origin_allowed("http://127.0.0.1:8000", "127.0.0.1:8000", LOOPBACK_HOSTS)
True
>>> origin_allowed("http://attacker.example", "127.0.0.1:8000", LOOPBACK_HOSTS)
False
"""

from __future__ import annotations

import ipaddress
from collections.abc import Collection
from urllib.parse import urlsplit

__all__ = ["ANY_HOST", "LOOPBACK_HOSTS", "allowed_hosts_for", "host_allowed", "host_name", "is_loopback",
           "origin_allowed"]

LOOPBACK_HOSTS: tuple[str, ...] = ("127.0.0.1", "localhost", "::1", "[::1]")
"""The ``Host`` names of this machine (IPv6 with and without brackets: a Host header has them)."""
ANY_HOST = "*"


def is_loopback(host: str) -> bool:
    """Whether a bind address (or host name) is this machine only: ``localhost`` or a loopback IP."""
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def allowed_hosts_for(host: str) -> tuple[str, ...]:
    """``Host`` names to accept when bound to ``host``: the loopback names, or any (``"*"``) for a public
    address."""
    return LOOPBACK_HOSTS if is_loopback(host) else (ANY_HOST,)


def host_name(host: str) -> str:
    """The name part of a ``Host`` header value (``name[:port]``, IPv6 in brackets), lower case."""
    host = host.strip()
    if host.startswith("["):
        return host.split("]")[0].lower() + "]"
    return host.rsplit(":", 1)[0].lower()


def host_allowed(host: str, allowed: Collection[str]) -> bool:
    """Whether a ``Host`` header value names one of the ``allowed`` names (lower case; ``"*"``: any)."""
    return ANY_HOST in allowed or host_name(host) in allowed


def origin_allowed(origin: str | None, host: str, allowed: Collection[str]) -> bool:
    """Whether a request with this ``Origin`` header comes from the server's own pages: no Origin (not sent
    by a browser's page, or a same-origin navigation), or one whose ``host[:port]`` is the request's ``Host``
    and whose host name is ``allowed``. ``Origin: null`` (a sandboxed or local-file page) is refused."""
    if origin is None:
        return True
    try:
        parts = urlsplit(origin.strip())
    except ValueError:
        return False
    if parts.scheme not in ("http", "https") or not parts.netloc or "@" in parts.netloc:
        return False
    return parts.netloc.lower() == host.strip().lower() and host_allowed(parts.netloc, allowed)
