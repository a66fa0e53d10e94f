"""The sepengine HTTP service: a FastAPI API over a database-backed job queue whose workers run
``sepengine.analysis.run_analysis``.

Layers (each only calls the one below): ``routers`` (HTTP shape only) -> ``services`` (rules,
validation beyond the schema, transactions) -> ``repositories`` (all SQL) -> ``models`` (ORM).
API schemas live in ``schemas`` and never leak ORM objects.
"""
