"""The strength database campaign (docs/database.md): the plan's tests on dask.distributed.

``plan`` (the TOML plan, the paper's by default), ``manifest`` (test settings, run keys,
result files, the manifest), ``runner`` (the Dask tasks and their dependencies, resume,
retries, progress), ``table`` (the rows in the criteria data format), ``cli``.
"""
