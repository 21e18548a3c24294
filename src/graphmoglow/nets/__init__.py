"""Conditioning networks of the couplings: skeleton graph partitions, S-GCN, ST-GCN, LSTM.

`graph` builds the spatial-configuration partition from a `Skeleton`; `sgcn` is the spatial
graph convolution of Eq. 9 / 11; `stgcn` the history encoder of Eq. 12; `recurrent` the
LSTM of Eq. 13 that turns them into a coupling's shift and scale.
"""
