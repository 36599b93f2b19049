<?xml version="1.0" encoding="UTF-8"?>
<edges>
    <edge id="g1" from="g_in" to="g_mid" numLanes="2" speed="13.89"/>
    <edge id="g2" from="g_mid" to="g_out" numLanes="2" speed="13.89"/>
</edges>
