"""Rerun recordings: the entity contract, writing, reading back, comparing, viewing."""

import os

# rerun's file sink logs every failed write (a full disk: several lines a second, in the run's
# and the recorder's stderr); the recording reports such a failure itself, as one line. Before
# rerun is first imported (it reads RUST_LOG then); a RUST_LOG of the user's wins.
os.environ.setdefault("RUST_LOG", "warn,re_log_encoding=off,re_sdk::recording_stream=off")
