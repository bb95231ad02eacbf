"""Making source demos: scripted motions, the scripted teleoperator, keyboard teleop, the task
linter and the foundation's scripted drive-look-pick demo."""
