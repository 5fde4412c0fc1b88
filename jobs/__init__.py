"""Queue-driven batch conversion of plant libraries.

    plantbake batch LIBRARY_DIR -o OUTDIR [-j N] [--memory-gb G] [--settings FILE]
    plantbake batch LIBRARY_DIR -o OUTDIR --queue redis://HOST:PORT/DB [--no-work] [--wait]
    plantbake worker --queue OUTDIR|redis://... [--concurrency N] [--memory-gb G] [--burst]
    plantbake status --queue OUTDIR|redis://... [--batch ID] [--json] [--watch]

On one machine ``batch`` converts the library itself with local workers; on a farm it only
queues and ``worker`` processes on every host claim the jobs (docs/queue.md).

Modules: ``discover`` (plant files, output names), ``batch`` (settings, companions, content
hashes, up-to-date checks, ledger rows), ``resources`` (memory estimates, default -j),
``payload`` (JSON job rows, validated), ``ledger`` (the queue and the record of every job:
atomic claims, leases, retries) with ``ledger_sqlite`` / ``ledger_redis``, ``queue`` (opening
a queue by URL), ``kinds`` (what a job runs), ``jobprocess`` (forked job processes),
``worker`` (slots, memory budget, local supervisor), ``progress`` (status, ETAs, live views),
``redact`` (no passwords in output), ``cli``.

Every machine running workers must see the library and OUTDIR under the same paths (a shared
filesystem); outputs are ``OUTDIR/<name>/`` with ``<name>`` from the input's path relative to
the library (``trees/oak.obj`` -> ``trees__oak``), the queue's own files are under
``OUTDIR/.plantbake/``.
"""
