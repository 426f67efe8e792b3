"""Experiments: the run-folder layout of a grid (`layout`, torch-free), the scratch / fine-tune /
MATE protocol of one Table-1 row (`protocol`), the grid runner (`grid`, local pool or Ray) and the
training benchmark (`bench`)."""
