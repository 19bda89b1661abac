# BenchMARL task formation_env/paper_exp1: Paper Exp. 1: two YSR-A robots, c21 = [-0.14, -0.14] m, the paper's start.
# Keys are formation_env keyword arguments (formation_env.EnvConfig); the task's
# name is its scenario. Override one with task.<key>=<value> on the command line.
max_cycles: 2000
