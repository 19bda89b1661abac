# BenchMARL task formation_env/triangle_loose: Equilateral triangle, side = 1.5 d.
# Keys are formation_env keyword arguments (formation_env.EnvConfig); the task's
# name is its scenario. Override one with task.<key>=<value> on the command line.
max_cycles: 2000
