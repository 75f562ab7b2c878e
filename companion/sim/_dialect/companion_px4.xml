<?xml version="1.0"?>
<!--
  The fake autopilot's dialect: MAVLink common plus the two ESC telemetry messages PX4 streams
  (ESC_INFO 290, ESC_STATUS 291) that pymavlink's bundled dialects lack. The field layout (names, types,
  order, array lengths) must match the MAVLink standard exactly, since it determines CRC_EXTRA and MAVSDK
  drops messages whose CRC does not match its own definitions.
  The include is resolved against pymavlink's common.xml at generation time (companion.sim.dialect).
-->
<mavlink>
  <include>common.xml</include>
  <version>3</version>
  <dialect>0</dialect>
  <enums>
    <enum name="ESC_CONNECTION_TYPE">
      <description>Connection protocol of the ESCs.</description>
      <entry value="0" name="ESC_CONNECTION_TYPE_PPM">
        <description>PPM ESC.</description>
      </entry>
      <entry value="1" name="ESC_CONNECTION_TYPE_SERIAL">
        <description>Serial bus ESC.</description>
      </entry>
      <entry value="2" name="ESC_CONNECTION_TYPE_ONESHOT">
        <description>OneShot PPM ESC.</description>
      </entry>
      <entry value="3" name="ESC_CONNECTION_TYPE_I2C">
        <description>I2C ESC.</description>
      </entry>
      <entry value="4" name="ESC_CONNECTION_TYPE_CAN">
        <description>CAN bus ESC.</description>
      </entry>
      <entry value="5" name="ESC_CONNECTION_TYPE_DSHOT">
        <description>DShot ESC.</description>
      </entry>
    </enum>
    <enum name="ESC_FAILURE_FLAGS" bitmask="true">
      <description>ESC failure flags.</description>
      <entry value="1" name="ESC_FAILURE_OVER_CURRENT">
        <description>Over current.</description>
      </entry>
      <entry value="2" name="ESC_FAILURE_OVER_VOLTAGE">
        <description>Over voltage.</description>
      </entry>
      <entry value="4" name="ESC_FAILURE_OVER_TEMPERATURE">
        <description>Over temperature.</description>
      </entry>
      <entry value="8" name="ESC_FAILURE_OVER_RPM">
        <description>Over rpm.</description>
      </entry>
      <entry value="16" name="ESC_FAILURE_INCONSISTENT_CMD">
        <description>Inconsistent (out of bounds) command.</description>
      </entry>
      <entry value="32" name="ESC_FAILURE_MOTOR_STUCK">
        <description>Motor stuck.</description>
      </entry>
      <entry value="64" name="ESC_FAILURE_GENERIC">
        <description>Generic failure.</description>
      </entry>
    </enum>
  </enums>
  <messages>
    <message id="290" name="ESC_INFO">
      <description>ESC information for lower rate streaming.</description>
      <field type="uint8_t" name="index" instance="true">Index of the first ESC in this message.</field>
      <field type="uint64_t" name="time_usec" units="us">Timestamp (time since system boot).</field>
      <field type="uint16_t" name="counter">Counter of data packets received.</field>
      <field type="uint8_t" name="count">Total number of ESCs in all messages of this type.</field>
      <field type="uint8_t" name="connection_type" enum="ESC_CONNECTION_TYPE">Connection type of all ESCs.</field>
      <field type="uint8_t" name="info">Online (bit set) / offline status of each ESC.</field>
      <field type="uint16_t[4]" name="failure_flags" enum="ESC_FAILURE_FLAGS">Failure flags of each ESC.</field>
      <field type="uint32_t[4]" name="error_count">Number of errors reported by each ESC since boot.</field>
      <field type="int16_t[4]" name="temperature" units="cdegC" invalid="[INT16_MAX]">Temperature of each ESC.</field>
    </message>
    <message id="291" name="ESC_STATUS">
      <description>ESC information for higher rate streaming.</description>
      <field type="uint8_t" name="index" instance="true">Index of the first ESC in this message.</field>
      <field type="uint64_t" name="time_usec" units="us">Timestamp (time since system boot).</field>
      <field type="int32_t[4]" name="rpm" units="rpm">Motor rpm reported by each ESC.</field>
      <field type="float[4]" name="voltage" units="V">Voltage measured by each ESC.</field>
      <field type="float[4]" name="current" units="A">Current measured by each ESC.</field>
    </message>
  </messages>
</mavlink>
