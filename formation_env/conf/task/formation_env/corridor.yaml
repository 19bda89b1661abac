# BenchMARL task formation_env/corridor: Three robots abreast (3 d wide) through a 1.8 d gap between two discs, to a goal.
# Keys are formation_env keyword arguments (formation_env.EnvConfig); the task's
# name is its scenario. Override one with task.<key>=<value> on the command line.
max_cycles: 4000
