<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS profile for APR Pianist: announce a new participant 30 times every 100 ms so that a
     subscriber started before its publisher is matched within ~0.1 s instead of stalling ~3 s. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="apr_participant" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <initialAnnouncements>
            <count>30</count>
            <period><nanosec>100000000</nanosec></period>
          </initialAnnouncements>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
</profiles>
