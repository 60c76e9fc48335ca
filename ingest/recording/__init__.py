"""The recording contract and its codec. What to open for what:

- the contract: ``channels`` (every topic and schema, spelled once), ``runmeta`` (the
  "dpp.run" record), ``schemas/`` and ``proto/`` (the dpp protobuf messages);
- the wire codec: ``wire`` (the module to import: ``encode_batch``, ``decode_batch``)
  over ``wirespec`` (message layouts) and ``wiredecode``;
- writing: ``recorder`` (the ``Recorder`` API) over ``opening`` (options, static
  messages), ``samples`` and ``events`` (checked arguments -> wire fields), ``foxglove``
  (calibrations, transforms, frames, scene), ``batching`` (batch windows and flushes),
  ``mcapout`` (the MCAP writer), ``checks`` (argument checkers); ``frames`` (PNG/JPEG);
- reading: ``reader`` (``iter_decoded``, ``read_info``) over ``payload`` (one message
  decoded), ``readinfo`` (the verified pass) and ``info`` (what it reports); ``scan``
  (the single-pass scanner ``dpp ingest`` and ``dpp info`` use) over ``mcaprecords`` (the
  MCAP records) and ``scanhash`` (the hashing thread); ``decoding`` and ``fastdecode``
  (the extractor's one message -> columns, the recorder's layouts read directly);
  ``identity`` (a file's SHA-256 and the run_id rule).
"""
