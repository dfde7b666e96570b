# Rerun recording of the run (see the README's "Recording layout").
_target_: nnmpc.viz.RerunLogger
path: ${nnmpc.default:} # relative paths are inside the run directory; null: write no file
spawn: ${nnmpc.default:} # open a local viewer
connect: ${nnmpc.default:} # stream to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy
enabled: ${nnmpc.default:}
trace_length: ${nnmpc.default:}
flush_every: ${nnmpc.default:} # flush the recording every N samples (keeps memory flat on long runs)
timeout: ${nnmpc.default:} # s to wait for the sinks at a flush and at the end (a viewer gone away must not hang the run)
