"""What several processes share: errors, topic keys, wire headers, Zenoh session, mission."""
