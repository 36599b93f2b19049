<?xml version="1.0" encoding="UTF-8"?>
<!-- Two-lane urban expressway (50 km/h) with an on-ramp whose acceleration lane ends 72 m after the ramp joins it: a
     driver on the ramp must find a gap in the main line within it (the driver-style world's merge layout). -->
<nodes>
    <node id="q_in" x="0.0" y="0.0" type="priority"/>
    <node id="q_ramp" x="153.59" y="-101.48" type="priority"/>
    <node id="q_merge" x="408.0" y="0.0" type="priority"/>
    <node id="q_drop" x="480.0" y="0.0" type="priority"/>
    <node id="q_out" x="1000.0" y="0.0" type="priority"/>
</nodes>
