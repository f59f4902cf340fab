import threading
import time

from gspr.index.base import ReadWriteLock


def test_readers_share_writers_exclude():
    lock = ReadWriteLock()
    log = []
    first_reader_in = threading.Event()
    release_first = threading.Event()

    def long_reader():
        with lock.read():
            first_reader_in.set()
            release_first.wait(5)
            log.append("reader1-out")

    def second_reader():
        with lock.read():
            log.append("reader2-in")  # must get in while reader 1 still holds the lock

    def writer():
        with lock.write():
            log.append("writer-in")

    t1 = threading.Thread(target=long_reader)
    t1.start()
    first_reader_in.wait(5)
    t2 = threading.Thread(target=second_reader)
    t2.start()
    t2.join(5)
    assert log == ["reader2-in"]
    tw = threading.Thread(target=writer)
    tw.start()
    time.sleep(0.1)
    assert "writer-in" not in log  # blocked by reader 1
    release_first.set()
    t1.join(5)
    tw.join(5)
    assert log == ["reader2-in", "reader1-out", "writer-in"]


def test_waiting_writer_goes_before_new_readers():
    lock = ReadWriteLock()
    log = []
    holding = threading.Event()
    release = threading.Event()

    def reader(name, hold=False):
        with lock.read():
            if hold:
                holding.set()
                release.wait(5)
            log.append(name)

    def writer():
        with lock.write():
            log.append("writer")

    t1 = threading.Thread(target=reader, args=("r1", True))
    t1.start()
    holding.wait(5)
    tw = threading.Thread(target=writer)
    tw.start()
    time.sleep(0.05)  # the writer is now waiting
    t3 = threading.Thread(target=reader, args=("r3",))
    t3.start()
    time.sleep(0.05)
    assert log == []  # r3 queues behind the waiting writer
    release.set()
    for t in (t1, tw, t3):
        t.join(5)
    assert log == ["r1", "writer", "r3"]
