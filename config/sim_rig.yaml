# Parameters of the simulated bench. One section per node; keep edits inside your node's section.

# --- tension_node (owner: load cells; docs/interfaces.md "tension_node") ---
/**/tension_node:
  ros__parameters:
    # in-process: the simulated rig injects its sensor (backend sim); on the virtual bench
    # the node runs with backend serial against the emulated displays instead
    backend: sim
    channels: [cable_a, cable_b]
    stale_after_s: 0.5
# --- end of tension_node ---
