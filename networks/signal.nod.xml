<?xml version="1.0" encoding="UTF-8"?>
<!-- Two-lane road of 800 m with a signalised pedestrian crossing halfway: queues form at red and discharge at
     green, the transients that identify a and b. -->
<nodes>
    <node id="g_in" x="0.0" y="0.0" type="priority"/>
    <node id="g_mid" x="400.0" y="0.0" type="traffic_light" tl="crossing"/>
    <node id="g_out" x="800.0" y="0.0" type="priority"/>
</nodes>
