"""The graph runtime every node uses: executor, parameters, QoS, topics, spin, realtime, LLC protocol."""
