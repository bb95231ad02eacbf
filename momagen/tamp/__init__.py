"""Task and motion planning for demo generation: constraints and methods, samplers, the search
(:mod:`.generator`) and its collaborators, and the rerun view of the search (:mod:`.search_log`)."""
