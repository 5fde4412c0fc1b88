"""Queue-driven batch conversion of plant libraries.

    plantbake batch LIBRARY_DIR -o OUTDIR [--queue redis://HOST:PORT/DB] [--settings FILE] [--wait]
    plantbake worker --queue OUTDIR|redis://... [--concurrency N] [--burst]
    plantbake status --queue OUTDIR|redis://... [--batch ID] [--json]

Modules: ``discover`` (plant files, output names), ``batch`` (settings, content hashes,
up-to-date checks, submitting), ``payload`` (JSON job messages, validated both ways),
``ledger`` (durable job state: SQLite table or Redis hashes, one interface), ``queue`` (huey
SqliteHuey / RedisHuey as a JSON-only transport + the ledger), ``worker`` (leases, heartbeats,
retries, atomic publishing), ``redact`` (no passwords in output), ``cli``.

Every machine running workers must see the library and OUTDIR under the same paths (a shared
filesystem); outputs are ``OUTDIR/<name>/`` with ``<name>`` from the input's path relative to
the library (``trees/oak.obj`` -> ``trees__oak``), the queue's own files are under
``OUTDIR/.plantbake/``.
"""
