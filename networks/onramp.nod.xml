<?xml version="1.0" encoding="UTF-8"?>
<!-- Two-lane motorway with a one-lane on-ramp joining an acceleration lane that ends after 200 m. -->
<nodes>
    <node id="m_in" x="0.0" y="0.0" type="priority"/>
    <node id="r_in" x="150.0" y="-120.0" type="priority"/>
    <node id="m_merge" x="400.0" y="0.0" type="priority"/>
    <node id="m_drop" x="600.0" y="0.0" type="priority"/>
    <node id="m_out" x="1000.0" y="0.0" type="priority"/>
</nodes>
