# One robot (a single run). campaign.robots=B runs B robots in one batched closed loop, each with
# its own draw of the scenario (docs/model.md#campaigns; distributions: nnmpc/scenarios/families.py).
robots: 1         # B: robots run together; robot b's scenario is drawn from (seed, b)
record: 4         # the recording shows the first `record` robots (of this shard), plus the aggregate series
shard: 0          # this process runs shard `shard` of `shards`: robots shard*B//shards .. (shard+1)*B//shards - 1
shards: 1         # merge the shards' run directories with nnmpc-aggregate
device: cpu       # where the batched tensors live: cpu, or cuda / cuda:N where present
