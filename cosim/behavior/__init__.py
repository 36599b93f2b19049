"""Behaviour of background traffic: vectorised IDM rollouts and fits of IDM parameters to logs (paper Eq. 1)."""


#: Fits restart their rollouts from the logged states every so many seconds. Over a whole log, one discrete decision
#: (going or stopping at a yellow light, a queue starting a step later) shifts an agent by tens of metres for the
#: rest of the log, so a few such agents outweigh everyone's car following; 5-s windows bound what each event weighs.
DEFAULT_WINDOW_S = 5.0
