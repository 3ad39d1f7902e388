"""Rerun recordings: the entity contract, writing, reading back, comparing, viewing."""
