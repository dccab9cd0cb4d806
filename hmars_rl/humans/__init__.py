"""Simulated humans: how a teammate acts on the guidance it gets (study teammates included)."""
