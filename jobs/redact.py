"""Keep queue credentials out of logs and status output.

``redact_url`` hides the password of a URL (``redis://:***@host:6379/0``); ``Redactor`` scrubs
known secrets from any text, and ``RedactingFilter`` applies it to every log record.
"""
from __future__ import annotations

import logging
from urllib.parse import unquote, urlsplit, urlunsplit

MASK = "***"


def url_secrets(url: str) -> list[str]:
    """The secret parts of a URL: its password, raw and percent-decoded."""
    try:
        parts = urlsplit(url)
    except ValueError:
        return []
    secrets = []
    if parts.password:
        secrets.append(parts.password)
        decoded = unquote(parts.password)
        if decoded != parts.password:
            secrets.append(decoded)
    return secrets


def redact_url(url: str) -> str:
    """``url`` with its password replaced by ``***`` (username and the rest kept)."""
    try:
        parts = urlsplit(url)
    except ValueError:
        return MASK
    if parts.password is None:
        return url
    user = parts.username or ""
    host = parts.hostname or ""
    if ":" in host:  # IPv6 literal
        host = f"[{host}]"
    netloc = f"{user}:{MASK}@{host}"
    if parts.port is not None:
        netloc += f":{parts.port}"
    return urlunsplit((parts.scheme, netloc, parts.path, parts.query, parts.fragment))


class Redactor:
    """Replace every occurrence of the given secrets in a text by ``***``."""

    def __init__(self, secrets=()):
        # longest first, so a secret containing another is masked whole
        self.secrets = sorted({s for s in secrets if s}, key=len, reverse=True)

    @classmethod
    def for_url(cls, url: str | None) -> "Redactor":
        return cls(url_secrets(url) if url else ())

    def __call__(self, text: str) -> str:
        for secret in self.secrets:
            text = text.replace(secret, MASK)
        return text


class RedactingFilter(logging.Filter):
    """A logging filter that renders each record and scrubs secrets from the message."""

    def __init__(self, redactor: Redactor):
        super().__init__()
        self.redactor = redactor

    def filter(self, record: logging.LogRecord) -> bool:
        if self.redactor.secrets:
            message = record.getMessage()
            if record.exc_info and not record.exc_text:
                record.exc_text = logging.Formatter().formatException(record.exc_info)
            if record.exc_text:
                record.exc_text = self.redactor(record.exc_text)
            record.msg = self.redactor(message)
            record.args = None
        return True


def install_log_redaction(url: str | None, logger: logging.Logger | None = None) -> Redactor:
    """Attach a RedactingFilter for ``url``'s password to every handler of ``logger`` (root)."""
    redactor = Redactor.for_url(url)
    logger = logger or logging.getLogger()
    filt = RedactingFilter(redactor)
    for handler in logger.handlers:
        handler.addFilter(filt)
    logger.addFilter(filt)
    return redactor
