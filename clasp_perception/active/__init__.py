"""Active touch: choose where to probe from the belief (policies), and the closed loop that
perceives, proposes, executes in the simulator and updates (explore)."""
