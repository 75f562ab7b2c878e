<?xml version="1.0"?>
<!--
  The fake autopilot's dialect: MAVLink common plus the messages PX4 v1.16 streams that pymavlink's bundled
  common lacks: ESC_INFO 290, ESC_STATUS 291, and from PX4's own common.xml LINK_NODE_STATUS 8,
  TIME_ESTIMATE_TO_TARGET 380, CURRENT_EVENT_SEQUENCE 411 and CURRENT_MODE 436. The field layout (names, types,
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
    <message id="8" name="LINK_NODE_STATUS">
      <description>Status generated in each node in the communication chain and injected into MAVLink stream.</description>
      <field type="uint64_t" name="timestamp" units="ms">Timestamp (time since system boot).</field>
      <field type="uint8_t" name="tx_buf" units="%">Remaining free transmit buffer space</field>
      <field type="uint8_t" name="rx_buf" units="%">Remaining free receive buffer space</field>
      <field type="uint32_t" name="tx_rate" units="bytes/s">Transmit rate</field>
      <field type="uint32_t" name="rx_rate" units="bytes/s">Receive rate</field>
      <field type="uint16_t" name="rx_parse_err" units="bytes">Number of bytes that could not be parsed correctly.</field>
      <field type="uint16_t" name="tx_overflows" units="bytes">Transmit buffer overflows. This number wraps around as it reaches UINT16_MAX</field>
      <field type="uint16_t" name="rx_overflows" units="bytes">Receive buffer overflows. This number wraps around as it reaches UINT16_MAX</field>
      <field type="uint32_t" name="messages_sent">Messages sent</field>
      <field type="uint32_t" name="messages_received">Messages received (estimated from counting seq)</field>
      <field type="uint32_t" name="messages_lost">Messages lost (estimated from counting seq)</field>
    </message>
    <message id="380" name="TIME_ESTIMATE_TO_TARGET">
      <description>Time/duration estimates for various events and actions given the current vehicle state and position.</description>
      <field type="int32_t" name="safe_return" units="s">Estimated time to complete the vehicle's configured "safe return" action from its current position (e.g. RTL, Smart RTL, etc.). -1 indicates that the vehicle is landed, or that no time estimate available.</field>
      <field type="int32_t" name="land" units="s">Estimated time for vehicle to complete the LAND action from its current position. -1 indicates that the vehicle is landed, or that no time estimate available.</field>
      <field type="int32_t" name="mission_next_item" units="s" invalid="-1">Estimated time for reaching/completing the currently active mission item. -1 means no time estimate available.</field>
      <field type="int32_t" name="mission_end" units="s" invalid="-1">Estimated time for completing the current mission. -1 means no mission active and/or no estimate available.</field>
      <field type="int32_t" name="commanded_action" units="s" invalid="-1">Estimated time for completing the current commanded action (i.e. Go To, Takeoff, Land, etc.). -1 means no action active and/or no estimate available.</field>
    </message>
    <message id="411" name="CURRENT_EVENT_SEQUENCE">
      <description>Regular broadcast for the current latest event sequence number for a component. This is used to check for dropped events.</description>
      <field type="uint16_t" name="sequence">Sequence number.</field>
      <field type="uint8_t" name="flags">Flag bitset.</field>
    </message>
    <message id="436" name="CURRENT_MODE">
      <description>Get the current mode.
        This should be emitted on any mode change, and broadcast at low rate (nominally 0.5 Hz).
        It may be requested using MAV_CMD_REQUEST_MESSAGE.
        See https://mavlink.io/en/services/standard_modes.html
      </description>
      <field type="uint8_t" name="standard_mode" enum="MAV_STANDARD_MODE">Standard mode.</field>
      <field type="uint32_t" name="custom_mode">A bitfield for use for autopilot-specific flags</field>
      <field type="uint32_t" name="intended_custom_mode" invalid="0">The custom_mode of the mode that was last commanded by the user (for example, with MAV_CMD_DO_SET_STANDARD_MODE, MAV_CMD_DO_SET_MODE or via RC). This should usually be the same as custom_mode. It will be different if the vehicle is unable to enter the intended mode, or has left that mode due to a failsafe condition. 0 indicates the intended custom mode is unknown/not supplied</field>
    </message>
  </messages>
</mavlink>
