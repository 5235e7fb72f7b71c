"""The status API: a cache of the bus (``state``) served by Flask (``app``),
run as the ``api`` process (``node``). docs/architecture.md §11."""
