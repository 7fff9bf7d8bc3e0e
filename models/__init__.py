"""Learned visual-servoing models (crops in, normalized scalar errors out)."""
