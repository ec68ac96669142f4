talker:
  ros__parameters:
    rate_hz: 20.0
    text: "hello from groot-ros"
listener:
  ros__parameters:
    expected_count: 10
