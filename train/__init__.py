"""Trainers (see issue 4)."""
