"""What a run leaves behind: simulate-and-write, metrics, the output folder, figures, the Graphviz export, the Meshcat replay."""
