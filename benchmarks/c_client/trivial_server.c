/*
 * A trivial GetPose server written on rcl in C: the transport floor of the GetPose benchmarks.
 *
 * usage: trivial_server SERVICE
 *
 * It serves pose_interp_interfaces/srv/GetPose at SERVICE from the node bench_c_trivial_server
 * and answers every request without looking anything up: one PoseStamped per requested stamp
 * (header.stamp = that stamp, frame_id "world", the identity pose), status OK for each, one
 * zero Twist per stamp when with_twist is true (else none), success true and an empty message.
 * A round trip of get_pose_client against it is what rcl, the rmw and the (de)serialisation of
 * the messages cost with no Python on either side.
 *
 * The response lives for the whole run: its sequences are allocated again only when a request
 * asks for more stamps than they hold, and are otherwise shortened or lengthened in place, so
 * the constant fields are written once per allocation and a request costs one pass over its
 * stamps.
 *
 * On stderr it prints the domain id, discovery range and rmw that rcl_init took from
 * ROS_DOMAIN_ID / ROS_AUTOMATIC_DISCOVERY_RANGE. It runs until SIGINT or SIGTERM, then
 * finalises everything and exits 0.
 *
 * Exit codes: 0 stopped by SIGINT or SIGTERM; 1 an rcl call failed, rcl used another domain id
 * than ROS_DOMAIN_ID, or no memory for a response; 2 usage. Every error is one line on stderr.
 */

#include <errno.h>
#include <signal.h>
#include <stdbool.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <geometry_msgs/msg/pose_stamped.h>
#include <geometry_msgs/msg/twist.h>
#include <pose_interp_interfaces/srv/get_pose.h>
#include <rcl/rcl.h>
#include <rosidl_runtime_c/primitives_sequence_functions.h>
#include <rosidl_runtime_c/string_functions.h>

#define PROG "trivial_server"
#define NODE_NAME "bench_c_trivial_server"
#define FRAME_ID "world"
/* how long one rcl_wait may block: the longest a stop request waits to be noticed */
#define WAIT_TIMEOUT_NS RCL_MS_TO_NS(100)

enum exit_code
{
  EXIT_OK = 0,
  EXIT_RCL = 1,
  EXIT_USAGE = 2,
};

#include "bench_rcl.h"

static const char USAGE[] = "usage: " PROG " SERVICE\n";

static volatile sig_atomic_t stop_requested = 0;

static void on_stop_signal(int signum)
{
  (void)signum;
  stop_requested = 1;
}

/* No SA_RESTART: nothing here blocks in a system call for long, and the loop polls the flag. */
static bool install_stop_handlers(void)
{
  struct sigaction action;
  memset(&action, 0, sizeof(action));
  action.sa_handler = on_stop_signal;
  sigemptyset(&action.sa_mask);
  return sigaction(SIGINT, &action, NULL) == 0 && sigaction(SIGTERM, &action, NULL) == 0;
}

/* ---- the response ---- */

/*
 * Each resize gives the sequence `size` elements holding the constant answer. Within its
 * capacity only `size` changes: the generated __fini functions finalise all `capacity`
 * elements, so the ones past `size` stay valid and keep their constant fields. Beyond it the
 * sequence is allocated again and every new element gets the constant fields once.
 */

static bool resize_poses(geometry_msgs__msg__PoseStamped__Sequence * poses, size_t size)
{
  if (size <= poses->capacity) {
    poses->size = size;
    return true;
  }
  geometry_msgs__msg__PoseStamped__Sequence__fini(poses);
  if (!geometry_msgs__msg__PoseStamped__Sequence__init(poses, size)) {
    return false;
  }
  for (size_t i = 0; i < size; ++i) {
    geometry_msgs__msg__PoseStamped * pose = &poses->data[i];
    if (!rosidl_runtime_c__String__assign(&pose->header.frame_id, FRAME_ID)) {
      return false;
    }
    /* __init already gives the message defaults (0, 0, 0 and w = 1); say it here too */
    pose->pose.position.x = 0.0;
    pose->pose.position.y = 0.0;
    pose->pose.position.z = 0.0;
    pose->pose.orientation.x = 0.0;
    pose->pose.orientation.y = 0.0;
    pose->pose.orientation.z = 0.0;
    pose->pose.orientation.w = 1.0;
  }
  return true;
}

static bool resize_status(rosidl_runtime_c__uint8__Sequence * status, size_t size)
{
  if (size <= status->capacity) {
    status->size = size;
    return true;
  }
  rosidl_runtime_c__uint8__Sequence__fini(status);
  if (!rosidl_runtime_c__uint8__Sequence__init(status, size)) {
    return false;
  }
  for (size_t i = 0; i < size; ++i) {
    status->data[i] = pose_interp_interfaces__srv__GetPose_Response__OK;
  }
  return true;
}

/* Twists are never written after __init, which zeroes them. */
static bool resize_twists(geometry_msgs__msg__Twist__Sequence * twists, size_t size)
{
  if (size <= twists->capacity) {
    twists->size = size;
    return true;
  }
  geometry_msgs__msg__Twist__Sequence__fini(twists);
  return geometry_msgs__msg__Twist__Sequence__init(twists, size);
}

/* The answer to one request, in `response` (success true and message "" since __init). */
static int fill_response(
  const pose_interp_interfaces__srv__GetPose_Request * request,
  pose_interp_interfaces__srv__GetPose_Response * response)
{
  size_t n = request->stamps.size;
  if (!resize_poses(&response->poses, n) || !resize_status(&response->status, n) ||
    !resize_twists(&response->twists, request->with_twist ? n : 0))
  {
    fprintf(stderr, PROG ": out of memory for a response of %zu stamps\n", n);
    return EXIT_RCL;
  }
  for (size_t i = 0; i < n; ++i) {
    response->poses.data[i].header.stamp = request->stamps.data[i];
  }
  return EXIT_OK;
}

/* ---- serving ---- */

static int serve(rcl_service_t * service, rcl_wait_set_t * wait_set)
{
  int rc = EXIT_RCL;
  pose_interp_interfaces__srv__GetPose_Request request;
  pose_interp_interfaces__srv__GetPose_Response response;
  bool request_ok = pose_interp_interfaces__srv__GetPose_Request__init(&request);
  bool response_ok = pose_interp_interfaces__srv__GetPose_Response__init(&response);
  if (!request_ok || !response_ok) {
    fprintf(stderr, PROG ": out of memory for a request and a response\n");
    goto done;
  }
  response.success = true;

  while (!stop_requested) {
    if (rcl_wait_set_clear(wait_set) != RCL_RET_OK) {
      rc = rcl_failed("rcl_wait_set_clear");
      goto done;
    }
    if (rcl_wait_set_add_service(wait_set, service, NULL) != RCL_RET_OK) {
      rc = rcl_failed("rcl_wait_set_add_service");
      goto done;
    }
    rcl_ret_t ret = rcl_wait(wait_set, WAIT_TIMEOUT_NS);
    if (ret == RCL_RET_TIMEOUT) {
      continue;
    }
    if (ret != RCL_RET_OK) {
      rc = rcl_failed("rcl_wait");
      goto done;
    }
    if (wait_set->services[0] == NULL) {
      continue;
    }
    /* one request per wake-up; another one already waiting wakes the next rcl_wait at once */
    rmw_request_id_t request_id;
    memset(&request_id, 0, sizeof(request_id));
    ret = rcl_take_request(service, &request_id, &request);
    if (ret == RCL_RET_SERVICE_TAKE_FAILED) {
      continue;
    }
    if (ret != RCL_RET_OK) {
      rc = rcl_failed("rcl_take_request");
      goto done;
    }
    rc = fill_response(&request, &response);
    if (rc != EXIT_OK) {
      goto done;
    }
    if (rcl_send_response(service, &request_id, &response) != RCL_RET_OK) {
      rc = rcl_failed("rcl_send_response");
      goto done;
    }
  }
  rc = EXIT_OK;
done:
  if (response_ok) {
    pose_interp_interfaces__srv__GetPose_Response__fini(&response);
  }
  if (request_ok) {
    pose_interp_interfaces__srv__GetPose_Request__fini(&request);
  }
  return rc;
}

int main(int argc, char ** argv)
{
  if (argc != 2 || argv[1][0] == '\0') {
    fputs(USAGE, stderr);
    return EXIT_USAGE;
  }
  const char * service_name = argv[1];
  /* before rcl_init, so that a stop during start-up is not lost: the loop then ends at once */
  if (!install_stop_handlers()) {
    fprintf(stderr, PROG ": sigaction failed: %s\n", strerror(errno));
    return EXIT_RCL;
  }

  bench_rcl_t b;
  rcl_service_t service = rcl_get_zero_initialized_service();
  rcl_wait_set_t wait_set = rcl_get_zero_initialized_wait_set();
  bool have_service = false, have_wait_set = false;
  int rc = bench_rcl_start(&b, NODE_NAME);
  if (rc != EXIT_OK) {
    goto cleanup;
  }
  rc = EXIT_RCL;

  /* the default service QoS (reliable, volatile, keep last 10), as rclpy's create_service */
  rcl_service_options_t service_options = rcl_service_get_default_options();
  const rosidl_service_type_support_t * type_support =
    ROSIDL_GET_SRV_TYPE_SUPPORT(pose_interp_interfaces, srv, GetPose);
  if (rcl_service_init(&service, &b.node, type_support, service_name, &service_options) !=
    RCL_RET_OK)
  {
    rc = rcl_failed("rcl_service_init");
    goto cleanup;
  }
  have_service = true;

  if (rcl_wait_set_init(&wait_set, 0, 0, 0, 0, 1, 0, &b.context, b.allocator) !=
    RCL_RET_OK)
  {
    rc = rcl_failed("rcl_wait_set_init");
    goto cleanup;
  }
  have_wait_set = true;

  rc = serve(&service, &wait_set);

cleanup:
  /* a failure while finishing only matters when the run itself went well */
  if (have_wait_set && rcl_wait_set_fini(&wait_set) != RCL_RET_OK && rc == EXIT_OK) {
    rc = rcl_failed("rcl_wait_set_fini");
  }
  if (have_service && rcl_service_fini(&service, &b.node) != RCL_RET_OK && rc == EXIT_OK) {
    rc = rcl_failed("rcl_service_fini");
  }
  rc = bench_rcl_finish(&b, rc);
  return rc;
}
