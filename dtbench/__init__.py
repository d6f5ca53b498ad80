"""dtbench: benchmark Decision Transformer-style policies on D4RL-style datasets."""

__version__ = "0.1.0"
