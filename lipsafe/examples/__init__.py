"""Runnable examples: ``python -m lipsafe.examples.quickstart`` is the README's quick start."""
