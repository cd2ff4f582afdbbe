"""The 3GPP TR 38.901 UMi channel model, per-message delays and schedulers.

The emulator calls `ChannelModel.deliver` / `deliver_batch` and holds messages in a `DelayLine`
(real time); vehicles call `ChannelModel.link_estimate` to predict their rate.
"""

from adamap.channel.delayline import DelayLine
from adamap.channel.model import ChannelModel, Delivery, Message

__all__ = ["ChannelModel", "DelayLine", "Delivery", "Message"]
