"""Thin DVC stage entry points: ``python -m stages.<name> ...``. Each is runnable alone."""
