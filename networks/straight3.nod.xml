<?xml version="1.0" encoding="UTF-8"?>
<!-- Three-lane straight road of 1 km, split into two 500 m sections. -->
<nodes>
    <node id="s_in" x="0.0" y="0.0" type="priority"/>
    <node id="s_mid" x="500.0" y="0.0" type="priority"/>
    <node id="s_out" x="1000.0" y="0.0" type="priority"/>
</nodes>
