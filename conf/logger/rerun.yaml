# Rerun recording of the run (see the README's "Recording layout").
_target_: nnmpc.viz.RerunLogger
path: run.rrd     # relative paths are inside the run directory; null: write no file
spawn: false      # open a local viewer
connect: null     # stream to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy
enabled: true
trace_length: 400
flush_every: 100  # flush the recording every N samples (keeps memory flat on long runs)
timeout: 10.0     # s to wait for the sinks at a flush and at the end (a viewer gone away must not hang the run)
