"""Action Chunking with Transformers (ACT) policy and temporal ensembling."""
