# The paper's search budget (MoMaGen, Algorithm 1 and its appendix): each subtask is solved once, in
# order, with up to 3 navigation retries (executed plans) and up to 200 base candidates; a subtask
# that fails fails the attempt, with no backtracking into earlier subtasks.
#   python -m momagen.search --task pick_cup --config configs/paper_budget.yaml
plans_per_phase: 3
base_candidates: 200
backtrack_phases: false
