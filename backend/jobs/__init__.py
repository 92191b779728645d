"""The job model and its lifecycle: kinds (parameters, planning), states, transitions and the queue
interface. The API's routes and the workers' tasks both call into this package; it imports neither."""
