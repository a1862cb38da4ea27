"""Evaluation of relit novel views."""
