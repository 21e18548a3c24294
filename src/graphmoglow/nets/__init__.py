"""Conditioning networks of the couplings: skeleton graph partitions, S-GCN, ST-GCN, LSTM,
and the history conditioning.

`graph` builds the spatial-configuration partition from a `Skeleton`; `sgcn` is the spatial
graph convolution of Eq. 9 / 11; `stgcn` the ST-GCN history network of Eq. 12;
`conditioning` turns a window into every target frame's conditioning (mask fill, history
and marker dropout, the history flattened or through the ST-GCN, controls); `recurrent` the
LSTM of Eq. 13 that turns x_b1 and the conditioning into a coupling's shift and scale.
"""
