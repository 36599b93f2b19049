"""Pictures of results: sweep reports and bird's-eye renders of runs."""


def pyplot():
    """matplotlib's pyplot on the headless Agg backend (imported on first use: plotting is never on a hot path)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt
