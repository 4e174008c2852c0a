"""Shared test settings: one PyTorch thread (fast for small nets, and deterministic)."""

import os

import matplotlib
import torch

matplotlib.use("Agg")
torch.set_num_threads(1)
os.environ.setdefault("MPLBACKEND", "Agg")
