# No demonstrations: the reward starts untrained (Table I "w/o demos").
num: 0
