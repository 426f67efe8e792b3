"""Embedding analysis: t-SNE of task embeddings, Mix-MATE mixing weights, and the whole analysis
of a bundle through `mate-rt` (`embeddings`)."""
