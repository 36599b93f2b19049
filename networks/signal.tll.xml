<?xml version="1.0" encoding="UTF-8"?>
<!-- A 30-s cycle: 14 s green, 3 s yellow, 13 s red for both lanes. -->
<tlLogics>
    <tlLogic id="crossing" type="static" programID="0" offset="0">
        <phase duration="14" state="GG"/>
        <phase duration="3" state="yy"/>
        <phase duration="13" state="rr"/>
    </tlLogic>
</tlLogics>
