"""CasADi least-squares planner (paper Sec. 4.6, eq. 34)."""
