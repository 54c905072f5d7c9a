"""Evaluation of the stack's models: episodes through implant_core, sweeps on Ray, the paper's tables and plots."""
