"""ROS 2 bags: ``msgtypes`` and ``msg/`` (the typestore with dpp_msgs), ``export``
(``dpp export ros2``) over ``convert`` (one converter per dpp topic), ``geometry`` and
``images``; ``topicmap`` over ``mapspec`` (the map's declared keys); ``extract`` (one bag
-> dataset rows, the per-file task of ``dpp ingest --map``) over ``bag`` (what a bag
holds), ``calibration`` (the stereo calibration it carries) and ``tables``."""
