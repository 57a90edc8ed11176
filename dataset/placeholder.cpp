namespace qlio::dataset {}
