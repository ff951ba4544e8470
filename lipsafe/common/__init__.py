"""The building blocks lipsafe's algorithms share: replay buffers with neighbour search and costs, the
neighbour index, the Lagrange multiplier, the shared losses, the batched critic ensemble, observation
flattening, argument checks. Users meet the public ones through :mod:`lipsafe` (``NeighbourReplayBuffer``,
``NeighbourHerReplayBuffer``); the rest are imported by module.
"""
