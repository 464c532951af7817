"""``lm-train``: the command that puts the training loop (``policy``) together with what it
borrows from above it, lm-export's int8 encoder for ``--int8-noise``."""
