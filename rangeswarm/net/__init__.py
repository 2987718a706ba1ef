"""The transport: Zenoh sessions and their bridge into asyncio, the key space, per-run
credentials, runtime and thread-state helpers, child lifelines. The only part of the core
that imports zenoh."""
