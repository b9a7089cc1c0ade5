"""How this machine runs the models: its CPU's features, the numeric precision, the thread
counts and the engine for the dense layers, chosen at run time (never hard-coded per ISA)."""
