"""Real-data loaders (method side: no simulator imports). ``broad``: BROAD benchmark trials."""
