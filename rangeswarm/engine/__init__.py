"""The engines: the vectorized reference simulator, and the channel's pure model of the
world under either clock (delivery, energy, lost edges, the real-time model's checks) with
its step log. No zenoh, no asyncio: the channel process is a shell around it."""
