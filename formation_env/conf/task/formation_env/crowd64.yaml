# BenchMARL task formation_env/crowd64: 64 robots into a grid of spacing 1.5 d, nearest-neighbour graph, crowd30's start density.
# Keys are formation_env keyword arguments (formation_env.EnvConfig); the task's
# name is its scenario. Override one with task.<key>=<value> on the command line.
max_cycles: 6000
