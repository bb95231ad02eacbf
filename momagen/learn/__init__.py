"""Empty by design: policy learning on generated data and its closed-loop evaluation come here
(issue 18)."""
