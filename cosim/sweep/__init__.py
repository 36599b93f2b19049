"""Behaviour-parameter sweeps: configs, the results store, local and Ray execution."""
