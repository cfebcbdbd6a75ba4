"""Racing trained policies: the hierarchical race in the full env, held-out evaluation, the physical-limit
reference lap, lap-table calibration, and race reports as data (text and files are views of them)."""
