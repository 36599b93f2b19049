<?xml version="1.0" encoding="UTF-8"?>
<!-- The connector into the ramp follows the ramp's arc through the junction (x_split's shape spans the 46 m until
     the ramp's lane parts from the outer lane), sampled every 1 m; netconvert's own would be a 5-point curve. -->
<connections>
    <connection from="x1" to="x2" fromLane="0" toLane="0"/>
    <connection from="x1" to="x2" fromLane="1" toLane="1"/>
    <connection from="x1" to="x2" fromLane="2" toLane="2"/>
    <connection from="x1" to="xoff" fromLane="0" toLane="0" shape="596.00,-8.00 600.00,-8.00 601.00,-8.00 602.00,-8.01 603.00,-8.03 604.00,-8.05 605.00,-8.08 606.00,-8.12 607.00,-8.16 608.00,-8.21 608.99,-8.27 609.99,-8.33 610.99,-8.40 611.99,-8.48 612.98,-8.56 613.98,-8.65 614.98,-8.75 615.97,-8.85 616.96,-8.96 617.96,-9.08 618.95,-9.20 619.94,-9.33 620.93,-9.47 621.92,-9.61 622.91,-9.76 623.90,-9.92 624.88,-10.08 625.87,-10.25 626.85,-10.42 627.84,-10.61 628.82,-10.79 629.80,-10.99 630.78,-11.19 631.76,-11.40 632.73,-11.62 633.71,-11.84 634.68,-12.06 635.66,-12.30 636.63,-12.54 637.59,-12.79 638.56,-13.04 639.53,-13.30 640.49,-13.57 641.45,-13.84 642.41,-14.12"/>
</connections>
