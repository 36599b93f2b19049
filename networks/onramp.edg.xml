<?xml version="1.0" encoding="UTF-8"?>
<edges>
    <edge id="m1" from="m_in" to="m_merge" numLanes="2" speed="25.0"/>
    <edge id="r1" from="r_in" to="m_merge" numLanes="1" speed="16.67" shape="150.0,-120.0 300.0,-30.0 400.0,-8.0"/>
    <edge id="m2" from="m_merge" to="m_drop" numLanes="3" speed="25.0"/>
    <edge id="m3" from="m_drop" to="m_out" numLanes="2" speed="25.0"/>
</edges>
