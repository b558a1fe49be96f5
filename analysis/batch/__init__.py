"""`phenorig batch LOGS... --out DIR`: reprocess many logs into one results table, in parallel and resumable.

Each log is analysed on its own (`analysis.pipeline.analyze`, kind from the
log) by a pool of worker processes (one per core), or by the workers of a Dask
distributed cluster with `--scheduler tcp://HOST:PORT`. The command line
process alone writes the batch's bookkeeping, so an interruption (Ctrl-C,
SIGTERM, a killed worker) never leaves half a record. Layout of DIR:

    logs/<name>/           analyze's outputs for one log (traits.csv, truth.csv, cloud.ply; damaged.csv,
                           the pairs a damaged log lost, when analysed with --allow-damaged)
    batch-state/<name>.json  written atomically once the log is finished: the log's path, size and
                           mtime (a changed log is redone) and its trait and truth rows
    results.csv, results.parquet   log,sample,trait,value,unit,method of every finished log
    truth.csv, truth.parquet       log,sample,trait,measured,truth,abs_error,rel_error (simulated logs)
    failures.csv           log,reason: logs that failed (corrupt, no pairs, ...); retried by a rerun
    plots/<trait>.png      histogram of the trait over the samples (plots/<trait>.per_leaf.png for
                           per-leaf rows)

`<name>` is the log's folder and file name plus a hash of its absolute path:
readable, and unique for equal file names in different folders. A rerun of
the same command skips every log whose record matches the file on disk. The
tables cover the logs of this command line, in the order given (folders and
globs sorted). `--workers` sizes the local pool (1: analyse in this process).
With a Dask cluster the workers must be able to read the logs at the same
paths and import phenorig; DIR need not be shared: the records travel back to
this process, which writes every table (a worker's cloud.ply then stays on
the worker's disk).
"""

from .command import BatchSummary, main, run_batch

__all__ = ["BatchSummary", "main", "run_batch"]
