"""Pictures of results: sweep reports and bird's-eye renders of runs."""
