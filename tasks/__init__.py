"""Rewardless environments and their oracles (numpy and gymnasium only, never torch)."""
