task_maps: [Boston_0_256, Paris_1_256]
task_planners: [oracle, hmars, mars, lhmoa]
seeds: 20
steps: 200
dyads: 12
workers: 2
