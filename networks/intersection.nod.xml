<?xml version="1.0" encoding="UTF-8"?>
<!-- Signalised four-way intersection: four 250 m arms with two lanes each way; turn connectors from netconvert. -->
<nodes>
    <node id="c" x="0.0" y="0.0" type="traffic_light" tlType="static" radius="12"/>
    <node id="w" x="-250.0" y="0.0" type="priority"/>
    <node id="e" x="250.0" y="0.0" type="priority"/>
    <node id="s" x="0.0" y="-250.0" type="priority"/>
    <node id="n" x="0.0" y="250.0" type="priority"/>
</nodes>
