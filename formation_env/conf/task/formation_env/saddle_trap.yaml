# BenchMARL task formation_env/saddle_trap: Two robots started on the stable set of Khatib's saddle (far side of the goal line).
# Keys are formation_env keyword arguments (formation_env.EnvConfig); the task's
# name is its scenario. Override one with task.<key>=<value> on the command line.
max_cycles: 1500
