/*
 * armlearn actuator link: the payloads a hardware bridge exchanges with controller-rt over
 * iceoryx2 (C/C++ bindings), services "<prefix>/state", "<prefix>/command" and "<prefix>/robot".
 *
 * Mirrors shared-types (Rust, #[repr(C)]); the layout is checked by shared-types/tests/c_layout.rs,
 * which compiles a program against this header and compares sizeof/offsetof with Rust.
 * iceoryx2 type names: ARMLEARN_PLANT_STATE_TYPE_NAME, ARMLEARN_COMMAND_TYPE_NAME and
 * ARMLEARN_ROBOT_DESCRIPTION_TYPE_NAME below ("armlearn::PlantState.v2", ...), which end in the
 * layout version: iceoryx2 refuses to connect a bridge whose type names differ from controller-rt's.
 * The services' names, settings and the iceoryx2 release are stated below the type names
 * (ARMLEARN_*_SERVICE_SUFFIX, ARMLEARN_*_MAX_PUBLISHERS, ..., ARMLEARN_ICEORYX2_VERSION), checked
 * by the same test against shared_types::link.
 */
#ifndef ARMLEARN_LINK_H
#define ARMLEARN_LINK_H

#include <stdint.h>

/* The layout version of the payloads below (shared_types::LINK_LAYOUT_VERSION); bumped on every
 * layout change. */
#define ARMLEARN_LINK_LAYOUT_VERSION 2
#define ARMLEARN_STR_(x) #x
#define ARMLEARN_STR(x) ARMLEARN_STR_(x)
/* The iceoryx2 type names to register the payloads under (shared_types::type_names). */
#define ARMLEARN_PLANT_STATE_TYPE_NAME "armlearn::PlantState.v" ARMLEARN_STR(ARMLEARN_LINK_LAYOUT_VERSION)
#define ARMLEARN_COMMAND_TYPE_NAME "armlearn::Command.v" ARMLEARN_STR(ARMLEARN_LINK_LAYOUT_VERSION)
#define ARMLEARN_ROBOT_DESCRIPTION_TYPE_NAME \
    "armlearn::RobotDescription.v" ARMLEARN_STR(ARMLEARN_LINK_LAYOUT_VERSION)

#define ARMLEARN_MAX_JOINTS 8

/* ---- The iceoryx2 services a bridge written against iceoryx2's C bindings must match ----------
 *
 * iceoryx2 release: ARMLEARN_ICEORYX2_VERSION (every Rust process is built with exactly this one,
 * pinned in the root Cargo.toml; services are not compatible across releases).
 *
 * Service names: "<prefix>/" ARMLEARN_*_SERVICE_SUFFIX, publish-subscribe, the prefix given to
 * every process with --prefix (default ARMLEARN_DEFAULT_PREFIX; 1-64 characters of A-Z a-z 0-9 _ -
 * separated by '/').
 *
 * Each service is opened (open-or-create: whichever process comes first creates it) with the
 * payload type details of its struct below (type name ARMLEARN_*_TYPE_NAME, size and alignment of
 * the struct, no user header) and exactly these settings; iceoryx2 refuses to open a service
 * whose stored settings are incompatible with the requested ones:
 *   ARMLEARN_<S>_MAX_PUBLISHERS                 max publishers
 *   ARMLEARN_<S>_MAX_SUBSCRIBERS                max subscribers
 *   ARMLEARN_<S>_SUBSCRIBER_MAX_BUFFER_SIZE     subscriber max buffer size (and each subscriber's
 *                                               own buffer size)
 *   ARMLEARN_<S>_HISTORY_SIZE                   history size
 *   ARMLEARN_<S>_SUBSCRIBER_MAX_BORROWED_SAMPLES subscriber max borrowed samples
 *   ARMLEARN_<S>_SAFE_OVERFLOW                  1: safe overflow enabled
 * and publishers with ARMLEARN_PUBLISHER_MAX_LOANED_SAMPLES loaned samples at most. Max nodes and
 * everything else: iceoryx2's defaults.
 *
 * The plant side publishes "state" and "robot" and subscribes to "command". Every command it
 * takes into force must carry the run's trust token (armlearn_command.token = controller-rt's
 * [run] token, given to the plant side with --token): a command with another token is refused
 * like a bad one, it neither feeds the command watchdog nor releases the hold. Otherwise any local
 * process could drive the arm past controller-rt's limits through the command topic.
 */
#define ARMLEARN_ICEORYX2_VERSION "0.9.3"
#define ARMLEARN_DEFAULT_PREFIX "armlearn"

#define ARMLEARN_STATE_SERVICE_SUFFIX "state"
#define ARMLEARN_STATE_MAX_PUBLISHERS 2
#define ARMLEARN_STATE_MAX_SUBSCRIBERS 4
#define ARMLEARN_STATE_SUBSCRIBER_MAX_BUFFER_SIZE 256
#define ARMLEARN_STATE_HISTORY_SIZE 1
#define ARMLEARN_STATE_SUBSCRIBER_MAX_BORROWED_SAMPLES 2
#define ARMLEARN_STATE_SAFE_OVERFLOW 1

#define ARMLEARN_COMMAND_SERVICE_SUFFIX "command"
#define ARMLEARN_COMMAND_MAX_PUBLISHERS 2
#define ARMLEARN_COMMAND_MAX_SUBSCRIBERS 4
#define ARMLEARN_COMMAND_SUBSCRIBER_MAX_BUFFER_SIZE 256
#define ARMLEARN_COMMAND_HISTORY_SIZE 0
#define ARMLEARN_COMMAND_SUBSCRIBER_MAX_BORROWED_SAMPLES 2
#define ARMLEARN_COMMAND_SAFE_OVERFLOW 1

#define ARMLEARN_ROBOT_SERVICE_SUFFIX "robot"
#define ARMLEARN_ROBOT_MAX_PUBLISHERS 2
#define ARMLEARN_ROBOT_MAX_SUBSCRIBERS 8
#define ARMLEARN_ROBOT_SUBSCRIBER_MAX_BUFFER_SIZE 2
#define ARMLEARN_ROBOT_HISTORY_SIZE 1
#define ARMLEARN_ROBOT_SUBSCRIBER_MAX_BORROWED_SAMPLES 2
#define ARMLEARN_ROBOT_SAFE_OVERFLOW 1

#define ARMLEARN_PUBLISHER_MAX_LOANED_SAMPLES 2

/* PlantState.flags bits */
#define ARMLEARN_STATE_HOLD                (1u << 0) /* plant in its safe hold (watchdog fired) */
#define ARMLEARN_STATE_TORQUE_MEASURED     (1u << 1) /* tau holds measured torques */
#define ARMLEARN_STATE_SIMULATED           (1u << 2) /* the plant is a simulation */
#define ARMLEARN_STATE_FAULT_INJECTED      (1u << 3) /* a fault was injected on purpose (tests) */
#define ARMLEARN_STATE_COMMAND_REJECTED    (1u << 4) /* last command refused or clamped */
#define ARMLEARN_STATE_GRAVITY_COMPENSATED (1u << 5) /* plant adds gravity compensation to torques */

/* Command.mode values */
#define ARMLEARN_MODE_TORQUE   0u /* u in N*m */
#define ARMLEARN_MODE_VELOCITY 1u /* u in rad/s */
#define ARMLEARN_MODE_HOLD     2u /* hold the current pose; u ignored */

/* One measurement of the plant, published at the link rate. 216 bytes, 8-byte aligned. */
typedef struct armlearn_plant_state {
    uint64_t seq;                        /* +1 per published state, from 0 at plant start */
    uint64_t stamp_ns;                   /* time of the measurement [ns], CLOCK_MONOTONIC */
    uint32_t n_joints;                   /* joints in use (<= ARMLEARN_MAX_JOINTS) */
    uint32_t flags;                      /* ARMLEARN_STATE_* bits */
    double q[ARMLEARN_MAX_JOINTS];       /* joint positions [rad] (prismatic [m]) */
    double qd[ARMLEARN_MAX_JOINTS];      /* joint velocities [rad/s] (prismatic [m/s]) */
    double tau[ARMLEARN_MAX_JOINTS];     /* measured joint torques [N*m], if TORQUE_MEASURED */
} armlearn_plant_state;

/* One actuator command, answering one state. 104 bytes, 8-byte aligned. */
typedef struct armlearn_command {
    uint64_t seq;                        /* +1 per published command, from 0 at controller start */
    uint64_t state_seq;                  /* seq of the state this command was computed from */
    uint64_t stamp_ns;                   /* time the command was computed [ns], CLOCK_MONOTONIC */
    uint64_t token;                      /* the run's trust token: the plant side refuses any other */
    uint32_t mode;                       /* ARMLEARN_MODE_* */
    uint32_t n_joints;                   /* joints in use (<= ARMLEARN_MAX_JOINTS) */
    double u[ARMLEARN_MAX_JOINTS];       /* per joint, in the unit of mode */
} armlearn_command;

/* armlearn_joint_description.kind values */
#define ARMLEARN_JOINT_REVOLUTE   0u /* rotation about the axis, with position limits */
#define ARMLEARN_JOINT_CONTINUOUS 1u /* rotation about the axis, unlimited */
#define ARMLEARN_JOINT_PRISMATIC  2u /* translation along the axis */

/* One movable joint of the robot description. 112 bytes, 8-byte aligned. */
typedef struct armlearn_joint_description {
    uint32_t kind;                       /* ARMLEARN_JOINT_* */
    int32_t parent;                      /* parent joint's body index, -1 = the fixed base */
    double origin_xyz[3];                /* joint frame origin in the parent body frame [m] */
    double origin_rpy[3];                /* joint frame orientation, URDF roll-pitch-yaw [rad]:
                                            R = Rz(yaw) Ry(pitch) Rx(roll) */
    double axis[3];                      /* unit joint axis in the joint frame */
    double position_min;                 /* lower position limit [rad or m], -inf if none */
    double position_max;                 /* upper position limit [rad or m], +inf if none */
    double velocity_max;                 /* velocity limit [rad/s or m/s], +inf if none */
    double effort_max;                   /* effort limit [N*m or N], +inf if none */
} armlearn_joint_description;

/* The plant's robot: published once at start-up on "<prefix>/robot" with history (a late
 * subscriber gets it); controller-rt refuses to run when it differs from its own model.
 * Fixed joints are merged into the following joint's origin. 984 bytes, 8-byte aligned. */
typedef struct armlearn_robot_description {
    uint32_t n_joints;                   /* joints in use (<= ARMLEARN_MAX_JOINTS), = state n_joints */
    int32_t ee_parent;                   /* body the end-effector frame is fixed to, -1 = base */
    uint8_t name[32];                    /* model name, UTF-8, NUL-padded (messages only) */
    armlearn_joint_description joints[ARMLEARN_MAX_JOINTS]; /* base to tip; unused are zero */
    double ee_xyz[3];                    /* end-effector frame origin in its body frame [m] */
    double ee_rpy[3];                    /* end-effector frame orientation, roll-pitch-yaw [rad] */
} armlearn_robot_description;

#if defined(__STDC_VERSION__) && __STDC_VERSION__ >= 201112L
_Static_assert(sizeof(armlearn_plant_state) == 216, "armlearn_plant_state layout");
_Static_assert(sizeof(armlearn_command) == 104, "armlearn_command layout");
_Static_assert(sizeof(armlearn_joint_description) == 112, "armlearn_joint_description layout");
_Static_assert(sizeof(armlearn_robot_description) == 984, "armlearn_robot_description layout");
#endif

#endif /* ARMLEARN_LINK_H */
