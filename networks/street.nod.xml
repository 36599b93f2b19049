<?xml version="1.0" encoding="UTF-8"?>
<!-- Two-lane urban street (50 km/h) of 1 km: free-flow following (the driver-style world's free-flow layout). -->
<nodes>
    <node id="t_in" x="0.0" y="0.0" type="priority"/>
    <node id="t_mid" x="500.0" y="0.0" type="priority"/>
    <node id="t_out" x="1000.0" y="0.0" type="priority"/>
</nodes>
