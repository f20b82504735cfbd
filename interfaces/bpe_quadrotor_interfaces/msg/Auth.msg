# Who sent a message the formation sends to itself, and its authentication (docs/security.md).
# With a formation key every sender fills tag = HMAC-SHA256(key, type name + the message serialised with an empty
# tag), so the tag covers the content, sender_id and counter; a receiver refuses a bad tag, a missing one, and a
# counter not above the last one it accepted from that sender on that topic. Without a key the tag is empty.

uint16 sender_id   # vehicle id of the sender (0: the flight tool)
uint64 counter     # strictly increasing per sender and topic; starts at the sender's wall clock [ns since 1970]
uint8[] tag        # 32 bytes with a key, else empty
