# The paper's reward with corrected constants (docs/model.md §3.1); it rewards loitering (§3.2).
preset: paper
w_arrival: 1.0  # episodic arrival weight
