"""What several processes share: errors, topic keys, wire headers, the session helper, the mission."""
