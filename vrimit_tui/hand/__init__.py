"""Hand input: joint layouts, the UDP wire formats, the receiver and the synthetic hand."""
