"""The recording contract and its codec: channel names (channels), the protobuf
schemas, the fast wire codec, the MCAP recorder and reader, frame encoding, the
single-pass scanner."""
