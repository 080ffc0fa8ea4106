"""What stands between a dataset and a batch: :mod:`.sampling` (reproducible point subsets per
sample, frame and epoch), :mod:`.transforms` (augmentation applied identically to every frame and
to the flow), :mod:`.wrappers` (the last frames of generated sequences, every clip of an action
sequence, memory and disk caches, a fresh point subset every epoch, ICP backward flows) and
:mod:`.flow_stats` (scene-flow statistics as a network samples them; the radius rule)."""
