"""Data: BOP and YCB-Video datasets, the CPU renderer, synthetic datasets and the procedural demo objects."""
