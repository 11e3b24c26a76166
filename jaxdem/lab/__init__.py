"""Simulated lab tests built from the engine: loading stages and test protocols (PFC style)."""
