# BenchMARL task formation_env/pentagon: Regular pentagon, side = d.
# Keys are formation_env keyword arguments (formation_env.EnvConfig); the task's
# name is its scenario. Override one with task.<key>=<value> on the command line.
max_cycles: 2000
