# BenchMARL task formation_env/swap: Square of side 1.5 d; each robot starts in the opposite slot and must pass.
# Keys are formation_env keyword arguments (formation_env.EnvConfig); the task's
# name is its scenario. Override one with task.<key>=<value> on the command line.
max_cycles: 2000
