rosbag2_bagfile_information:
  version: 9
  storage_identifier: mcap
  duration:
    nanoseconds: 12861488883
  starting_time:
    nanoseconds_since_epoch: 1797276750717028601
  message_count: 7030
  topics_with_message_count:
    - topic_metadata:
        name: /rosout
        type: rcl_interfaces/msg/Log
        serialization_format: cdr
        offered_qos_profiles:
        - history: unknown
          depth: 0
          reliability: reliable
          durability: transient_local
          deadline:
            sec: 9223372036
            nsec: 854775807
          lifespan:
            sec: 10
            nsec: 0
          liveliness: automatic
          liveliness_lease_duration:
            sec: 9223372036
            nsec: 854775807
          avoid_ros_namespace_conventions: false
        - history: unknown
          depth: 0
          reliability: reliable
          durability: transient_local
          deadline:
            sec: 9223372036
            nsec: 854775807
          lifespan:
            sec: 10
            nsec: 0
          liveliness: automatic
          liveliness_lease_duration:
            sec: 9223372036
            nsec: 854775807
          avoid_ros_namespace_conventions: false
        type_description_hash: RIHS01_e28ce254ca8abc06abf92773b74602cdbf116ed34fbaf294fb9f81da9f318eac
      message_count: 11
    - topic_metadata:
        name: /perturbation/applied
        type: implant_msgs/msg/AppliedPerturbation
        serialization_format: cdr
        offered_qos_profiles:
        - history: unknown
          depth: 0
          reliability: reliable
          durability: volatile
          deadline:
            sec: 9223372036
            nsec: 854775807
          lifespan:
            sec: 9223372036
            nsec: 854775807
          liveliness: automatic
          liveliness_lease_duration:
            sec: 9223372036
            nsec: 854775807
          avoid_ros_namespace_conventions: false
        type_description_hash: RIHS01_2154a3ff80de6ffde2474e5c27fb566f939e3e3ed000991247a2a890db2f5303
      message_count: 1002
    - topic_metadata:
        name: /perturbation/nuisance
        type: implant_msgs/msg/NuisanceFeatures
        serialization_format: cdr
        offered_qos_profiles:
        - history: unknown
          depth: 0
          reliability: reliable
          durability: volatile
          deadline:
            sec: 9223372036
            nsec: 854775807
          lifespan:
            sec: 9223372036
            nsec: 854775807
          liveliness: automatic
          liveliness_lease_duration:
            sec: 9223372036
            nsec: 854775807
          avoid_ros_namespace_conventions: false
        type_description_hash: RIHS01_df38ed1f5ab698da1b5dfa990b59af03c9780448398df4358ac51ffd392da441
      message_count: 0
    - topic_metadata:
        name: /sim/action
        type: implant_msgs/msg/ActionCommand
        serialization_format: cdr
        offered_qos_profiles:
        - history: unknown
          depth: 0
          reliability: reliable
          durability: volatile
          deadline:
            sec: 9223372036
            nsec: 854775807
          lifespan:
            sec: 9223372036
            nsec: 854775807
          liveliness: automatic
          liveliness_lease_duration:
            sec: 9223372036
            nsec: 854775807
          avoid_ros_namespace_conventions: false
        type_description_hash: RIHS01_39503e0d02bf4f878f5cc55107df6d206ba078e57c52a0c3c968cf8586cc0dfe
      message_count: 1002
    - topic_metadata:
        name: /sim/state_perturbation
        type: implant_msgs/msg/StatePerturbation
        serialization_format: cdr
        offered_qos_profiles:
        - history: unknown
          depth: 0
          reliability: reliable
          durability: volatile
          deadline:
            sec: 9223372036
            nsec: 854775807
          lifespan:
            sec: 9223372036
            nsec: 854775807
          liveliness: automatic
          liveliness_lease_duration:
            sec: 9223372036
            nsec: 854775807
          avoid_ros_namespace_conventions: false
        type_description_hash: RIHS01_c2c3563e485efdb721e28370f703efd7a8352932c760373a407a43c275dbce91
      message_count: 0
    - topic_metadata:
        name: /clock
        type: rosgraph_msgs/msg/Clock
        serialization_format: cdr
        offered_qos_profiles:
        - history: unknown
          depth: 0
          reliability: best_effort
          durability: volatile
          deadline:
            sec: 9223372036
            nsec: 854775807
          lifespan:
            sec: 9223372036
            nsec: 854775807
          liveliness: automatic
          liveliness_lease_duration:
            sec: 9223372036
            nsec: 854775807
          avoid_ros_namespace_conventions: false
        type_description_hash: RIHS01_692f7a66e93a3c83e71765d033b60349ba68023a8c689a79e48078bcb5c58564
      message_count: 1001
    - topic_metadata:
        name: /diagnostics
        type: diagnostic_msgs/msg/DiagnosticArray
        serialization_format: cdr
        offered_qos_profiles:
        - history: unknown
          depth: 0
          reliability: reliable
          durability: volatile
          deadline:
            sec: 9223372036
            nsec: 854775807
          lifespan:
            sec: 9223372036
            nsec: 854775807
          liveliness: automatic
          liveliness_lease_duration:
            sec: 9223372036
            nsec: 854775807
          avoid_ros_namespace_conventions: false
        type_description_hash: RIHS01_5a8a36efb05fb25070fa0fb3810290c0e6cd4862b54a8fb975a1ee8dc55a333e
      message_count: 9
    - topic_metadata:
        name: /joint_states
        type: sensor_msgs/msg/JointState
        serialization_format: cdr
        offered_qos_profiles:
        - history: unknown
          depth: 0
          reliability: reliable
          durability: volatile
          deadline:
            sec: 9223372036
            nsec: 854775807
          lifespan:
            sec: 9223372036
            nsec: 854775807
          liveliness: automatic
          liveliness_lease_duration:
            sec: 9223372036
            nsec: 854775807
          avoid_ros_namespace_conventions: false
        type_description_hash: RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
      message_count: 1001
    - topic_metadata:
        name: /planner/action
        type: implant_msgs/msg/ActionCommand
        serialization_format: cdr
        offered_qos_profiles:
        - history: unknown
          depth: 0
          reliability: reliable
          durability: volatile
          deadline:
            sec: 9223372036
            nsec: 854775807
          lifespan:
            sec: 9223372036
            nsec: 854775807
          liveliness: automatic
          liveliness_lease_duration:
            sec: 9223372036
            nsec: 854775807
          avoid_ros_namespace_conventions: false
        type_description_hash: RIHS01_39503e0d02bf4f878f5cc55107df6d206ba078e57c52a0c3c968cf8586cc0dfe
      message_count: 1001
    - topic_metadata:
        name: /planner/diagnostics
        type: implant_msgs/msg/PlannerDiagnostics
        serialization_format: cdr
        offered_qos_profiles:
        - history: unknown
          depth: 0
          reliability: reliable
          durability: volatile
          deadline:
            sec: 9223372036
            nsec: 854775807
          lifespan:
            sec: 9223372036
            nsec: 854775807
          liveliness: automatic
          liveliness_lease_duration:
            sec: 9223372036
            nsec: 854775807
          avoid_ros_namespace_conventions: false
        type_description_hash: RIHS01_12284391ae81b859c41617e360dbdf4f626c848f4f2e19d040ee461af202e689
      message_count: 1001
    - topic_metadata:
        name: /sim/episode_step
        type: implant_msgs/msg/EpisodeStep
        serialization_format: cdr
        offered_qos_profiles:
        - history: unknown
          depth: 0
          reliability: reliable
          durability: volatile
          deadline:
            sec: 9223372036
            nsec: 854775807
          lifespan:
            sec: 9223372036
            nsec: 854775807
          liveliness: automatic
          liveliness_lease_duration:
            sec: 9223372036
            nsec: 854775807
          avoid_ros_namespace_conventions: false
        type_description_hash: RIHS01_67646f64c960f7d1bfe786e2ed75623e7ad52b60bc07305a7dbe052be8b51867
      message_count: 1002
  compression_format: ''
  compression_mode: ''
  relative_file_paths:
    - run.mcap
  files:
    - path: run.mcap
      starting_time:
        nanoseconds_since_epoch: 1797276750717028601
      duration:
        nanoseconds: 12861488883
      message_count: 7030
  custom_data: ~
  ros_distro: jazzy
