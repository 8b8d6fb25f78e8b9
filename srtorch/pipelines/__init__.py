"""Pipelines: whole jobs built from the stages (registration, photometric, SR, HDR, demosaic).

Each stage stays usable on its own; pipelines return result objects with the
intermediates (homographies, photometric models, weights, cost history).
"""
