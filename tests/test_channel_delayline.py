"""DelayLine: order and timing with a fake clock."""

from adamap.channel.delayline import DelayLine


def test_releases_by_time_with_a_fake_clock():
    line = DelayLine()
    line.push(ue_id=1, deliver_at_s=0.030, payload="a")
    line.push(ue_id=2, deliver_at_s=0.010, payload="b")
    line.push(ue_id=3, deliver_at_s=0.020, payload="c")
    assert line.next_due_s() == 0.010
    assert line.pop_due(0.005) == []
    assert line.pop_due(0.020) == ["b", "c"]
    assert len(line) == 1
    assert line.pop_due(1.0) == ["a"]
    assert line.next_due_s() is None


def test_ties_keep_push_order():
    line = DelayLine()
    for name in "xyz":
        line.push(ue_id=ord(name), deliver_at_s=0.5, payload=name)
    assert line.pop_due(0.5) == ["x", "y", "z"]


def test_a_ue_never_overtakes_itself():
    line = DelayLine()
    line.push(ue_id=7, deliver_at_s=0.100, payload="first")
    held_at = line.push(ue_id=7, deliver_at_s=0.050, payload="second")
    line.push(ue_id=8, deliver_at_s=0.050, payload="other")
    assert held_at == 0.100
    assert line.pop_due(0.060) == ["other"]
    assert line.pop_due(0.100) == ["first", "second"]
