"""Training data: rendered textured scenes (``rendered``), the v2 mix of generated and rendered
pairs (``mix``), and the precomputed pool of rendered pairs the training loop reads (``pool``)."""
