"""`forcefield view`: the Rerun view of the stack (Fig. 7 of the paper)."""
