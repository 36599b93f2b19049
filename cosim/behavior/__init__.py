"""Behaviour of background traffic: vectorised IDM rollouts and fits of IDM parameters to logs (paper Eq. 1)."""
