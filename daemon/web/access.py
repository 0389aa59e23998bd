"""Who may look at the operator's page and who may drive the cart through it.

- Bound to a loopback address and no ``control.token`` set: only this computer can connect; no
  token is asked. A foreign web page open in a browser on this computer could still send requests
  to 127.0.0.1, so: every control is a POST with a JSON body (``Content-Type: application/json``,
  which a foreign page cannot send without a CORS preflight, and no CORS is ever granted); a request
  whose ``Origin`` is not this server is refused (403); the ``Host`` must be a loopback name (a DNS
  rebinding page has its own host name there: 403).
- Bound to any other address, or a token set: every request of the API and the page needs the
  token, as ``Authorization: Bearer TOKEN`` (controls: only so) or, for the read-only GETs (the
  page, status, plots, the live stream), as ``?token=TOKEN`` in the URL (401 without). No
  cookies are set, so no foreign page can ride on a session. The static scripts and styles are
  public (they are the package's own files).
"""

from __future__ import annotations

import hmac
import ipaddress
import logging
import secrets
from urllib.parse import urlsplit

from stemflex.config.network import LOOPBACK_NAMES, is_loopback

log = logging.getLogger(__name__)

class Access:
    """The token policy of one listener. ``token`` None: no token is asked (loopback only)."""

    def __init__(self, bind_host: str, configured_token: str | None) -> None:
        self.loopback = is_loopback(bind_host)
        self.generated = False
        if configured_token:
            self.token: str | None = configured_token
        elif self.loopback:
            self.token = None
        else:
            self.token = secrets.token_urlsafe(24)
            self.generated = True

    @property
    def required(self) -> bool:
        return self.token is not None

    def bearer_ok(self, authorization: str | None) -> bool:
        if self.token is None:
            return True
        if not authorization or not authorization.startswith("Bearer "):
            return False
        return hmac.compare_digest(authorization[len("Bearer ") :].strip().encode(), self.token.encode())

    def query_ok(self, token: str | None) -> bool:
        if self.token is None:
            return True
        return token is not None and hmac.compare_digest(token.encode(), self.token.encode())

    def host_ok(self, host_header: str | None) -> bool:
        """DNS rebinding: on loopback without a token the Host must name this computer."""
        if self.token is not None:
            return True
        if not host_header:
            return False
        host = (urlsplit("//" + host_header).hostname or "").lower()
        if host in LOOPBACK_NAMES:
            return True
        try:  # literal addresses only: a name is never resolved here (that is what rebinding abuses)
            return ipaddress.ip_address(host).is_loopback
        except ValueError:
            return False

    @staticmethod
    def origin_ok(origin: str | None, host_header: str | None) -> bool:
        """A browser sends Origin on a POST: it must be this very server (scheme://Host)."""
        if origin is None:
            return True  # not a browser (curl, the tests' client): the token or loopback decides
        parts = urlsplit(origin)
        return parts.scheme in ("http", "https") and parts.netloc == (host_header or "")
