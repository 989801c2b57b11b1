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
#include <rcl/discovery_options.h>
#include <rcl/error_handling.h>
#include <rcl/rcl.h>
#include <rmw/types.h>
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

/* ---- rcl ---- */

static int rcl_failed(const char * what)
{
  fprintf(stderr, PROG ": %s failed: %s\n", what, rcl_get_error_string().str);
  rcl_reset_error();
  return EXIT_RCL;
}

static bool parse_domain_id(const char * text, size_t * out)
{
  char * end = NULL;
  errno = 0;
  if (text[0] == '-' || text[0] == '+') {
    return false;
  }
  unsigned long long value = strtoull(text, &end, 10);
  if (errno != 0 || end == text || *end != '\0') {
    return false;
  }
  *out = (size_t)value;
  return true;
}

/*
 * Prints, in the same words as get_pose_client, what rcl_init took from the environment; fails
 * when the domain id is not the one ROS_DOMAIN_ID names (a client there would never find us).
 */
static int report_domain(rcl_context_t * context)
{
  size_t domain_id = 0;
  if (rcl_context_get_domain_id(context, &domain_id) != RCL_RET_OK) {
    return rcl_failed("rcl_context_get_domain_id");
  }
  const rmw_context_t * rmw_context = rcl_context_get_rmw_context(context);
  const char * range = "?";
  const char * rmw = "?";
  if (rmw_context != NULL) {
    rmw = rmw_context->implementation_identifier;
    const char * name = rcl_automatic_discovery_range_to_string(
      rmw_context->options.discovery_options.automatic_discovery_range);
    if (name != NULL) {
      range = name;
    }
  }
  const char * env_domain = getenv("ROS_DOMAIN_ID");
  const char * env_range = getenv("ROS_AUTOMATIC_DISCOVERY_RANGE");
  fprintf(stderr, PROG ": rcl domain id %zu (ROS_DOMAIN_ID=%s), discovery range %s "
    "(ROS_AUTOMATIC_DISCOVERY_RANGE=%s), rmw %s\n", domain_id,
    env_domain ? env_domain : "<unset>", range, env_range ? env_range : "<unset>",
    rmw);
  size_t wanted = 0;
  if (env_domain != NULL && env_domain[0] != '\0' &&
    (!parse_domain_id(env_domain, &wanted) || wanted != domain_id))
  {
    fprintf(stderr, PROG ": rcl uses domain id %zu, not ROS_DOMAIN_ID=%s\n", domain_id,
      env_domain);
    return EXIT_RCL;
  }
  return EXIT_OK;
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

  int rc = EXIT_RCL;
  rcl_allocator_t allocator = rcl_get_default_allocator();
  rcl_init_options_t init_options = rcl_get_zero_initialized_init_options();
  rcl_context_t context = rcl_get_zero_initialized_context();
  rcl_node_t node = rcl_get_zero_initialized_node();
  rcl_service_t service = rcl_get_zero_initialized_service();
  rcl_wait_set_t wait_set = rcl_get_zero_initialized_wait_set();
  bool have_options = false, have_context = false, have_node = false, have_service = false;
  bool have_wait_set = false;

  if (rcl_init_options_init(&init_options, allocator) != RCL_RET_OK) {
    rc = rcl_failed("rcl_init_options_init");
    goto cleanup;
  }
  have_options = true;
  /* no argv (SERVICE is not a ROS argument); domain id and discovery range left at their
   * defaults, so rcl_init reads ROS_DOMAIN_ID and ROS_AUTOMATIC_DISCOVERY_RANGE */
  if (rcl_init(0, NULL, &init_options, &context) != RCL_RET_OK) {
    rc = rcl_failed("rcl_init");
    goto cleanup;
  }
  have_context = true;
  rc = report_domain(&context);
  if (rc != EXIT_OK) {
    goto cleanup;
  }
  rc = EXIT_RCL;

  rcl_node_options_t node_options = rcl_node_get_default_options();
  /* logging is not configured here, so no /rosout publisher either */
  node_options.enable_rosout = false;
  if (rcl_node_init(&node, NODE_NAME, "", &context, &node_options) != RCL_RET_OK) {
    rc = rcl_failed("rcl_node_init");
    goto cleanup;
  }
  have_node = true;
  /* rcl_node_init keeps a copy */
  if (rcl_node_options_fini(&node_options) != RCL_RET_OK) {
    rc = rcl_failed("rcl_node_options_fini");
    goto cleanup;
  }

  /* the default service QoS (reliable, volatile, keep last 10), as rclpy's create_service */
  rcl_service_options_t service_options = rcl_service_get_default_options();
  const rosidl_service_type_support_t * type_support =
    ROSIDL_GET_SRV_TYPE_SUPPORT(pose_interp_interfaces, srv, GetPose);
  if (rcl_service_init(&service, &node, type_support, service_name, &service_options) !=
    RCL_RET_OK)
  {
    rc = rcl_failed("rcl_service_init");
    goto cleanup;
  }
  have_service = true;

  if (rcl_wait_set_init(&wait_set, 0, 0, 0, 0, 1, 0, &context, allocator) != RCL_RET_OK) {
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
  if (have_service && rcl_service_fini(&service, &node) != RCL_RET_OK && rc == EXIT_OK) {
    rc = rcl_failed("rcl_service_fini");
  }
  if (have_node && rcl_node_fini(&node) != RCL_RET_OK && rc == EXIT_OK) {
    rc = rcl_failed("rcl_node_fini");
  }
  if (have_context) {
    if (rcl_shutdown(&context) != RCL_RET_OK && rc == EXIT_OK) {
      rc = rcl_failed("rcl_shutdown");
    }
    if (rcl_context_fini(&context) != RCL_RET_OK && rc == EXIT_OK) {
      rc = rcl_failed("rcl_context_fini");
    }
  }
  if (have_options && rcl_init_options_fini(&init_options) != RCL_RET_OK && rc == EXIT_OK) {
    rc = rcl_failed("rcl_init_options_fini");
  }
  return rc;
}
