"""Faces over the runtime for the ecosystem: Gymnasium, interactive play, reports."""
