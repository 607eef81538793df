backend: csv
project: moprl
mode: offline
