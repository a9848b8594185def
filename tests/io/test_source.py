"""The three readers open_log returns are LogSources, with None where a format has no meta or ground truth."""

from test_bag import EXAMPLE, bag_from_log
from test_tum import write_tum

from clasp_perception.io import LogMeta, LogReader, LogSource, TumReader, open_log
from clasp_perception.io.bag import BagReader


def test_every_reader_is_a_log_source(tmp_path):
    bag = bag_from_log(EXAMPLE, tmp_path / "rec.bag", "ros1", joints=False)
    readers = [open_log(EXAMPLE), open_log(write_tum(tmp_path / "tum")), open_log(bag)]
    assert [type(r) for r in readers] == [LogReader, TumReader, BagReader]
    for reader in readers:
        assert isinstance(reader, LogSource)
        assert len(reader) > 0
    log, tum, bag_reader = readers
    assert isinstance(log.meta, LogMeta) and isinstance(bag_reader.meta, LogMeta)
    assert log.groundtruth() and bag_reader.groundtruth() is None
    assert tum.meta is None and tum.groundtruth() is None
