# BenchMARL task formation_env/obstacle_field: Triangle of side 1.5 d across six seeded random discs to a goal 2 m away.
# Keys are formation_env keyword arguments (formation_env.EnvConfig); the task's
# name is its scenario. Override one with task.<key>=<value> on the command line.
max_cycles: 4000
