"""Client of the reward service (httpx, numpy, gymnasium; never torch)."""
