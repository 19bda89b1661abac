# BenchMARL task formation_env/paper_exp2: Paper Exp. 2: as Exp. 1 with the paper's second start.
# Keys are formation_env keyword arguments (formation_env.EnvConfig); the task's
# name is its scenario. Override one with task.<key>=<value> on the command line.
max_cycles: 2000
