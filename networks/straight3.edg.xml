<?xml version="1.0" encoding="UTF-8"?>
<edges>
    <edge id="s1" from="s_in" to="s_mid" numLanes="3" speed="25.0"/>
    <edge id="s2" from="s_mid" to="s_out" numLanes="3" speed="25.0"/>
</edges>
