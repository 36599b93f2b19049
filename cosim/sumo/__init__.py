"""SUMO: lane graph -> plain XML -> netconvert (cached), routes and vTypes, the libsumo session."""
