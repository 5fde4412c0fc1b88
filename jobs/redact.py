"""Keep queue credentials out of logs and status output.

``redact_url`` hides the password of a URL, in the user part (``redis://:***@host:6379/0``)
and in query parameters (``?password=***``); ``Redactor`` scrubs known secrets (those and the
``PLANTBAKE_REDIS_PASSWORD`` environment variable) from any text, and ``RedactingFilter``
applies it to every log record.
"""
from __future__ import annotations

import logging
import os
import re
from urllib.parse import parse_qsl, unquote, urlsplit

MASK = "***"
#: environment variable holding the Redis password (keeps it out of argv and shell history)
PASSWORD_ENV = "PLANTBAKE_REDIS_PASSWORD"
#: query parameters that carry a secret
SECRET_PARAMS = ("password", "passwd", "pass", "pw")
_USERINFO = re.compile(r"^([a-z][a-z0-9+.-]*://)([^@/?#]*)@", re.IGNORECASE)
_PARAM = re.compile(r"([?&;](?:%s)=)([^&;#]*)" % "|".join(SECRET_PARAMS), re.IGNORECASE)


def _with_decoded(values: list[str]) -> list[str]:
    out = []
    for v in values:
        if v:
            out.append(v)
            if unquote(v) != v:
                out.append(unquote(v))
    return out


def url_secrets(url: str) -> list[str]:
    """The secret parts of a URL: its password (user part and query), raw and decoded."""
    found = []
    m = _USERINFO.match(url)
    if m and ":" in m.group(2):
        found.append(m.group(2).split(":", 1)[1])
    found += [v for _, v in _PARAM.findall(url)]
    try:
        found += [v for k, v in parse_qsl(urlsplit(url).query) if k.lower() in SECRET_PARAMS]
    except ValueError:
        pass
    return _with_decoded(found)


def redact_url(url: str) -> str:
    """``url`` with its password replaced by ``***`` (username and the rest kept); works on
    malformed URLs too (a bad port), never raises."""
    m = _USERINFO.match(url)
    if m and ":" in m.group(2):
        user = m.group(2).split(":", 1)[0]
        url = f"{m.group(1)}{user}:{MASK}@{url[m.end():]}"
    return _PARAM.sub(lambda p: p.group(1) + MASK, url)


class Redactor:
    """Replace every occurrence of the given secrets in a text by ``***``."""

    def __init__(self, secrets=()):
        # longest first, so a secret containing another is masked whole
        self.secrets = sorted({s for s in secrets if s}, key=len, reverse=True)

    @classmethod
    def for_url(cls, url: str | None) -> "Redactor":
        """Secrets of ``url`` plus the password from ``PLANTBAKE_REDIS_PASSWORD``."""
        secrets = url_secrets(url) if url else []
        return cls(secrets + _with_decoded([os.environ.get(PASSWORD_ENV, "")]))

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
