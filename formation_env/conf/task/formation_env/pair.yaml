# BenchMARL task formation_env/pair: Two robots side by side at spacing d, random start.
# Keys are formation_env keyword arguments (formation_env.EnvConfig); the task's
# name is its scenario. Override one with task.<key>=<value> on the command line.
max_cycles: 1500
